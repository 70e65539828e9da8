# The paper's experiment 4.1 (Adversarial Object Generation, Jiang et al.): a 3D-DCGAN trained
# on a synthetic prior of three merged cylinders, then finetuned by policy gradient to MINIMIZE
# Dex-Net's robust grasp quality, against a plain continuation from the same checkpoint (the same
# finetune with constant weights).
#
#   pipeline run pipelines/grasp.yaml
#   pipeline run pipelines/grasp.yaml --set pg.iterations=800   # only pg and what follows re-run
#
# Paper scale: ~4-5 hours on a 2-core CPU, minutes on a GPU (build with --features cuda and
# run with --set gan.device=cuda --set pg.device=cuda --set plain.device=cuda).
name: grasp
seed: 7
stages:
  prior:
    kind: csg_prior
    with: { count: 8192, resolution: 32, cylinders: 3 }
  gan:
    kind: train_gan
    inputs: { data: prior.voxels }
    with: { iterations: 2000, batch_size: 64 }
  pg:
    kind: pg_finetune
    inputs: { checkpoint: gan.checkpoint, data: prior.voxels }
    with: { iterations: 500, batch_size: 64, objective: minimize, quality: { kind: grasp } }
  plain:
    # The control: the same finetune with constant weights (same update order, same draws, the
    # quality still computed and logged); the weights are the only difference from `pg`.
    kind: pg_finetune
    inputs: { checkpoint: gan.checkpoint, data: prior.voxels }
    with: { iterations: 500, batch_size: 64, objective: minimize, weights: constant, quality: { kind: grasp } }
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
      title: "Mean robust grasp quality of 567 samples"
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
      title: "After the branch point: PG finetune against plain continuation"
      moving_average: 25
      labels: { pg: "PG finetune (minimize)", plain: "plain continuation" }
outputs:
  hist.figure: results/grasp/histogram.png
  hist.svg: results/grasp/histogram.svg
  hist.bins: results/grasp/bins.parquet
  stats.summary: results/grasp/summary.parquet
  quality_pg.scores: results/grasp/scores_pg.parquet
  quality_plain.scores: results/grasp/scores_plain.parquet
  render_pg.figure: results/grasp/samples_pg.png
  render_plain.figure: results/grasp/samples_plain.png
  curves.figure: results/grasp/curves.png
  curves.svg: results/grasp/curves.svg
  pg.log: results/grasp/log_pg.parquet
  plain.log: results/grasp/log_plain.parquet
