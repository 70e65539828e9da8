# The README's main job: the grasp experiment of pipelines/grasp.yaml scaled down so that it
# finishes in minutes on a 2-core CPU, yet still shows both branches (policy-gradient finetune
# against the plain continuation, the same finetune with constant weights), the histogram, the
# summary and the sample renders.
#
#   pipeline run pipelines/quick.yaml          # results in results/quick/
#   pipeline run pipelines/quick.yaml          # again: nothing runs
#   pipeline status pipelines/quick.yaml --set pg.iterations=40
#
# Smaller than the paper: 16x fewer GAN channels, z of 32, 512 prior objects, 600 + 100/100
# iterations at batch 16, 64 samples per branch.
name: quick
seed: 7
stages:
  prior:
    kind: csg_prior
    with: { count: 512, resolution: 32, cylinders: 3 }
  gan:
    kind: train_gan
    inputs: { data: prior.voxels }
    with:
      iterations: 600
      batch_size: 16
      z_dim: 32
      g_widths: [32, 16, 8]
      d_widths: [8, 16, 32]
      mbd_kernels: 16
      mbd_kernel_dim: 4
      # The paper's rates (0.0025 / 1e-5) are tuned for its 16x wider networks and thousands of
      # iterations; at this size the discriminator never catches up and G stalls on grey noise.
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
  hist:
    kind: histogram
    inputs: { pg: quality_pg.scores, plain: quality_plain.scores }
    with:
      title: "Mean robust grasp quality (quick run, 64 samples each)"
      xlabel: "mean robust Ferrari-Canny quality"
      labels: { pg: "PG finetune (minimize)", plain: "plain continuation" }
  stats:
    kind: summary
    inputs: { pg: quality_pg.scores, plain: quality_plain.scores }
    with: { reference: plain }
  render_pg:
    kind: render
    inputs: { meshes: mesh_pg.meshes }
  render_plain:
    kind: render
    inputs: { meshes: mesh_plain.meshes }
  curves:
    kind: training_curves
    inputs: { pg: pg.log, plain: plain.log }
    with:
      title: "After the branch point: PG finetune against plain continuation (quick run)"
      moving_average: 10
      labels: { pg: "PG finetune (minimize)", plain: "plain continuation" }
outputs:
  hist.figure: results/quick/histogram.png
  hist.svg: results/quick/histogram.svg
  hist.bins: results/quick/bins.parquet
  stats.summary: results/quick/summary.parquet
  quality_pg.scores: results/quick/scores_pg.parquet
  quality_plain.scores: results/quick/scores_plain.parquet
  render_pg.figure: results/quick/samples_pg.png
  render_plain.figure: results/quick/samples_plain.png
  curves.figure: results/quick/curves.png
  curves.svg: results/quick/curves.svg
  pg.log: results/quick/log_pg.parquet
  plain.log: results/quick/log_plain.parquet
