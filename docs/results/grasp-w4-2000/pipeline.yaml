# The grasp experiment (4.1) with the 4x-narrower GAN of docs/results/grasp-w4 at the paper's
# 2000 iterations before the branches. It is pipelines/grasp.yaml with the 4x settings written
# out and the 2000 pretraining iterations split as 1000 (`gan`, the cached checkpoint of the
# grasp-w4 run) + 1000 resumed (`gan2`). A resumed train_gan continues the seeded noise and
# batches of the iterations it starts from, so gan2's checkpoint is byte for byte the one of
# 2000 straight iterations (stages/tests/training_stages.rs checks this), and everything after
# it is what `pipeline run pipelines/grasp.yaml` with the grasp-w4 overrides and
# --set gan.iterations=2000 computes, but for the histogram's title (which names this run).
name: grasp
seed: 7
stages:
  prior:
    kind: csg_prior
    with: { count: 8192, resolution: 32, cylinders: 3 }
  gan:
    kind: train_gan
    inputs: { data: prior.voxels }
    with: &gan4x
      iterations: 1000
      batch_size: 64
      g_widths: [64, 32, 16]
      d_widths: [16, 32, 64]
      lr_g: 0.001
      lr_d: 0.0002
      d_first_batch_norm: false
  gan2:
    kind: train_gan
    inputs: { data: prior.voxels, resume: gan.checkpoint }
    with: *gan4x
  pg:
    kind: pg_finetune
    inputs: { checkpoint: gan2.checkpoint, data: prior.voxels }
    with:
      iterations: 500
      batch_size: 64
      objective: minimize
      quality: { kind: grasp }
      lr_g: 0.001
      lr_d: 0.0002
  plain:
    kind: train_gan
    inputs: { data: prior.voxels, resume: gan2.checkpoint }
    with:
      iterations: 500
      batch_size: 64
      g_widths: [64, 32, 16]
      d_widths: [16, 32, 64]
      lr_g: 0.001
      lr_d: 0.0002
      d_first_batch_norm: false
  sample_pg:
    kind: sample
    inputs: { checkpoint: pg.checkpoint }
    with: { count: 567 }
  sample_plain:
    kind: sample
    inputs: { checkpoint: plain.checkpoint }
    with: { count: 567 }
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
      title: "Mean robust grasp quality of 567 samples (4x-narrower GAN, 2000 + 500/500 its)"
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
outputs:
  hist.figure: results/grasp-w4-2000/histogram.png
  hist.svg: results/grasp-w4-2000/histogram.svg
  hist.bins: results/grasp-w4-2000/bins.parquet
  stats.summary: results/grasp-w4-2000/summary.parquet
  quality_pg.scores: results/grasp-w4-2000/scores_pg.parquet
  quality_plain.scores: results/grasp-w4-2000/scores_plain.parquet
  render_pg.figure: results/grasp-w4-2000/samples_pg.png
  render_plain.figure: results/grasp-w4-2000/samples_plain.png
  gan2.log: results/grasp-w4-2000/log_gan2.parquet
  pg.log: results/grasp-w4-2000/log_pg.parquet
  plain.log: results/grasp-w4-2000/log_plain.parquet
