# The finetune's variants against one control on the components experiment (the paper's 4.2:
# minimize the connected components of the remeshed sample), at the quick size over 5 seeds;
# the companion of pipelines/quick-variants.yaml (the grasp experiment). Its GANs are the same
# stage with the same parameters and inputs, so after that pipeline they are cache hits.
#
#   pipeline run pipelines/quick-variants-components.yaml   # results/quick-variants-components/
#
# Each variant is a mapping that sets every parameter the axis varies; `paper` is Algorithm 1.
# The variants are those of the grasp study less `grasps40` (a grasp count means nothing to
# this quality).
name: quick-variants-components
seed: 7
stages:
  prior:
    kind: csg_prior
    with: { count: 512, resolution: 32, cylinders: 3 }
  gan:
    kind: train_gan
    matrix: { seed: [1, 2, 3, 4, 5] }
    inputs: { data: prior.voxels }
    with:
      iterations: 600
      batch_size: 16
      z_dim: 32
      g_widths: [32, 16, 8]
      d_widths: [8, 16, 32]
      mbd_kernels: 16
      mbd_kernel_dim: 4
      lr_g: 0.001
      lr_d: 0.0002
      d_first_batch_norm: false
  pg:
    kind: pg_finetune
    matrix:
      variant:
        - { name: paper, weights: paper, objective: minimize, discriminator: plain, d_update: always, surrogate: "off" }
        - { name: shuffled, weights: shuffled, objective: minimize, discriminator: plain, d_update: always, surrogate: "off" }
        - { name: maximize, weights: paper, objective: maximize, discriminator: plain, d_update: always, surrogate: "off" }
        - { name: gated, weights: paper, objective: minimize, discriminator: plain, d_update: gated, surrogate: "off" }
        - { name: rank, weights: rank, objective: minimize, discriminator: plain, d_update: always, surrogate: "off" }
        - { name: exponential, weights: exponential, objective: minimize, discriminator: plain, d_update: always, surrogate: "off" }
        - { name: advantage, weights: advantage, objective: minimize, discriminator: plain, d_update: always, surrogate: "off" }
        - { name: weighted, weights: paper, objective: minimize, discriminator: weighted, d_update: always, surrogate: "off" }
        - { name: importance, weights: paper, objective: minimize, discriminator: importance, d_update: always, surrogate: "off" }
        - { name: surrogate, weights: paper, objective: minimize, discriminator: plain, d_update: always, surrogate: blend }
    inputs: { checkpoint: gan.checkpoint, data: prior.voxels }
    with:
      iterations: 100
      batch_size: 16
      lr_g: 0.001
      lr_d: 0.0002
      objective: "${matrix.variant.objective}"
      weights: "${matrix.variant.weights}"
      discriminator: "${matrix.variant.discriminator}"
      d_update: "${matrix.variant.d_update}"
      surrogate: { mode: "${matrix.variant.surrogate}", warmup: 20 }
      quality: { kind: components }
  plain:
    # The control: the same finetune with constant weights (same update order, same draws, the
    # quality still computed and logged); the weights are the only difference from `pg`.
    kind: pg_finetune
    inputs: { checkpoint: gan.checkpoint, data: prior.voxels }
    with: { iterations: 100, batch_size: 16, lr_g: 0.001, lr_d: 0.0002, objective: minimize, weights: constant, quality: { kind: components } }
  sample_pg:
    kind: sample
    inputs: { checkpoint: pg.checkpoint }
    with: { count: 64 }
  sample_plain:
    kind: sample
    inputs: { checkpoint: plain.checkpoint }
    with: { count: 64 }
  mesh_pg:
    kind: remesh
    inputs: { voxels: sample_pg.voxels }
  mesh_plain:
    kind: remesh
    inputs: { voxels: sample_plain.voxels }
  quality_pg:
    kind: components
    inputs: { meshes: mesh_pg.meshes }
  quality_plain:
    kind: components
    inputs: { meshes: mesh_plain.meshes }
  effect:
    kind: compare
    inputs: { treatment: "quality_pg.scores[*]", control: "quality_plain.scores[*]" }
    with:
      objective: minimize
      treatment_label: finetune variant
      control_label: constant weights
      title: "Connected components: each variant vs constant weights (quick size, 5 seeds)"
outputs:
  effect.table: results/quick-variants-components/compare.parquet
  effect.figure: results/quick-variants-components/forest.png
  effect.svg: results/quick-variants-components/forest.svg
  quality_pg.scores[*]: results/quick-variants-components/scores_pg.parquet
  quality_plain.scores[*]: results/quick-variants-components/scores_plain.parquet
  pg.log[*]: results/quick-variants-components/log_pg.parquet
  plain.log[*]: results/quick-variants-components/log_plain.parquet
