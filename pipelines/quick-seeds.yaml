# The quick experiment (pipelines/quick.yaml) replicated over 3 seeds, read with a `compare`
# stage: per seed the PG finetune's shift against the plain continuation (the same finetune with
# constant weights) in plain-std units (Welch's t, Mann–Whitney), and the mean shift over the
# seeds with a bootstrap 95% interval, as a table and a forest plot. Minutes on a 2-core CPU (3× the quick run).
#
#   pipeline run pipelines/quick-seeds.yaml                 # results in results/quick-seeds/
#   pipeline run pipelines/quick-seeds.yaml --set gan.matrix.seed=[1,2,3,4,5]   # 2 more seeds
#   pipeline dag pipelines/quick-seeds.yaml                 # instances grouped by stage
#
# The seed axis sits on `gan`; every stage that takes a gan instance's output follows it
# (gan@seed=2 → pg@seed=2 → sample_pg@seed=2 → …), and `effect` gathers both branches' scores
# with `[*]`, pairing them by seed.
name: quick-seeds
seed: 7
stages:
  prior:
    kind: csg_prior
    with: { count: 512, resolution: 32, cylinders: 3 }
  gan:
    kind: train_gan
    matrix: { seed: [1, 2, 3] }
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
    inputs: { checkpoint: gan.checkpoint, data: prior.voxels }
    with: { iterations: 100, batch_size: 16, lr_g: 0.001, lr_d: 0.0002, objective: minimize, quality: { kind: grasp } }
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
  curves:
    kind: training_curves
    inputs: { pg: pg.log, plain: plain.log }
    with:
      title: "After the branch point: PG finetune against plain continuation (quick run)"
      moving_average: 10
      labels: { pg: "PG finetune (minimize)", plain: "plain continuation" }
  effect:
    kind: compare
    inputs: { treatment: "quality_pg.scores[*]", control: "quality_plain.scores[*]" }
    with:
      objective: minimize
      treatment_label: PG finetune
      control_label: plain continuation
      title: "Mean robust grasp quality, PG vs plain (quick run, 64 samples per branch and seed)"
outputs:
  effect.table: results/quick-seeds/compare.parquet
  effect.figure: results/quick-seeds/forest.png
  effect.svg: results/quick-seeds/forest.svg
  quality_pg.scores[*]: results/quick-seeds/scores_pg.parquet
  quality_plain.scores[*]: results/quick-seeds/scores_plain.parquet
  curves.figure: results/quick-seeds/curves_{seed}.png
  pg.log: results/quick-seeds/log_pg_{seed}.parquet
  plain.log: results/quick-seeds/log_plain_{seed}.parquet
