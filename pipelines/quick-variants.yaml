# The finetune's variants (stages/gan/src/pg.md) against one control, on the quick experiment
# (pipelines/quick.yaml) over 5 seeds: the plain branch is the same finetune with constant
# weights, and `pg` adds a `variant` axis, so `compare` reads one group per variant (its shift
# against the plain continuation of the same seed, in plain-std units, and the mean shift over
# the seeds with a bootstrap 95% interval). The setup of issue #13's study at the quick size:
# 5 GANs, 5 × 11 finetunes, 5 × 12 sample → remesh → grasp chains; about 30 quick runs of CPU.
#
#   pipeline check pipelines/quick-variants.yaml
#   pipeline run pipelines/quick-variants.yaml --only 'pg@variant=paper'   # one variant's chains
#   pipeline run pipelines/quick-variants.yaml                             # results/quick-variants/
#
# Each variant is a mapping that sets every parameter the axis varies; `paper` is Algorithm 1.
name: quick-variants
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
        - { name: paper, weights: paper, objective: minimize, discriminator: plain, d_update: always, surrogate: "off", grasps: 10 }
        - { name: shuffled, weights: shuffled, objective: minimize, discriminator: plain, d_update: always, surrogate: "off", grasps: 10 }
        - { name: maximize, weights: paper, objective: maximize, discriminator: plain, d_update: always, surrogate: "off", grasps: 10 }
        - { name: gated, weights: paper, objective: minimize, discriminator: plain, d_update: gated, surrogate: "off", grasps: 10 }
        - { name: rank, weights: rank, objective: minimize, discriminator: plain, d_update: always, surrogate: "off", grasps: 10 }
        - { name: exponential, weights: exponential, objective: minimize, discriminator: plain, d_update: always, surrogate: "off", grasps: 10 }
        - { name: advantage, weights: advantage, objective: minimize, discriminator: plain, d_update: always, surrogate: "off", grasps: 10 }
        - { name: weighted, weights: paper, objective: minimize, discriminator: weighted, d_update: always, surrogate: "off", grasps: 10 }
        - { name: importance, weights: paper, objective: minimize, discriminator: importance, d_update: always, surrogate: "off", grasps: 10 }
        - { name: surrogate, weights: paper, objective: minimize, discriminator: plain, d_update: always, surrogate: blend, grasps: 10 }
        - { name: grasps40, weights: paper, objective: minimize, discriminator: plain, d_update: always, surrogate: "off", grasps: 40 }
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
      quality: { kind: grasp, grasp: { grasps: "${matrix.variant.grasps}" } }
  plain:
    # The control: the same finetune with constant weights (same update order, same draws, the
    # quality still computed and logged); the weights are the only difference from `pg`.
    kind: pg_finetune
    inputs: { checkpoint: gan.checkpoint, data: prior.voxels }
    with: { iterations: 100, batch_size: 16, lr_g: 0.001, lr_d: 0.0002, objective: minimize, weights: constant, quality: { kind: grasp } }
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
    kind: grasp_quality
    inputs: { meshes: mesh_pg.meshes }
  quality_plain:
    kind: grasp_quality
    inputs: { meshes: mesh_plain.meshes }
  effect:
    kind: compare
    inputs: { treatment: "quality_pg.scores[*]", control: "quality_plain.scores[*]" }
    with:
      objective: minimize
      treatment_label: finetune variant
      control_label: constant weights
      title: "Robust grasp quality: each variant vs constant weights (quick size, 5 seeds)"
outputs:
  effect.table: results/quick-variants/compare.parquet
  effect.figure: results/quick-variants/forest.png
  effect.svg: results/quick-variants/forest.svg
  quality_pg.scores[*]: results/quick-variants/scores_pg.parquet
  quality_plain.scores[*]: results/quick-variants/scores_plain.parquet
  pg.log[*]: results/quick-variants/log_pg.parquet
  plain.log[*]: results/quick-variants/log_plain.parquet
