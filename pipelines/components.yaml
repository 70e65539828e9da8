# The paper's experiment 4.2: a 3D-DCGAN trained on voxelized KIT object models, then
# finetuned by policy gradient to MINIMIZE the number of connected components of the remeshed
# sample, against a plain continuation from the same checkpoint (the same finetune with constant
# weights).
#
# The KIT object models (Kasper, Xue, Dillmann, IJRR 2012; the 800-face versions shipped with
# Dex-Net) are expected in data/kit/ (OBJ files); point elsewhere with
#   pipeline run pipelines/components.yaml --set meshes.path=/path/to/kit
name: components
seed: 11
stages:
  meshes:
    kind: load_meshes
    with: { path: data/kit, skip_bad: false }
  voxels:
    kind: voxelize
    inputs: { meshes: meshes.meshes }
    with: { resolution: 32, margin: 1, rotations: 0 }
  data:
    # The paper left three very thin KIT models in, voxelized into pieces, as bad data that raises
    # the component count of the plain GAN. Ours voxelizes every KIT model into one solid, so the
    # thin objects are made here; `--set data.count=0` trains on the meshes alone.
    kind: thin_objects
    inputs: { voxels: voxels.voxels }
    with: { count: 3 }
  gan:
    kind: train_gan
    inputs: { data: data.voxels }
    with: { iterations: 1000, batch_size: 64 }
  pg:
    kind: pg_finetune
    inputs: { checkpoint: gan.checkpoint, data: data.voxels }
    with: { iterations: 500, batch_size: 64, objective: minimize, quality: { kind: components } }
  plain:
    # The control: the same finetune with constant weights (same update order, same draws, the
    # quality still computed and logged); the weights are the only difference from `pg`.
    kind: pg_finetune
    inputs: { checkpoint: gan.checkpoint, data: data.voxels }
    with: { iterations: 500, batch_size: 64, objective: minimize, weights: constant, quality: { kind: components } }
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
    kind: components
    inputs: { meshes: mesh_pg.meshes }
  quality_plain:
    kind: components
    inputs: { meshes: mesh_plain.meshes }
  hist:
    kind: histogram
    inputs: { pg: quality_pg.scores, plain: quality_plain.scores }
    with:
      title: "Connected components of 567 samples"
      xlabel: "connected components"
      labels: { pg: "PG finetune (minimize)", plain: "plain continuation" }
  stats:
    kind: summary
    inputs: { pg: quality_pg.scores, plain: quality_plain.scores }
    with: { reference: plain }
  # The components split into solid pieces and enclosed voids (the sign of each surface's
  # enclosed volume; solids + voids = components).
  stats_solids:
    kind: summary
    inputs: { pg: quality_pg.scores, plain: quality_plain.scores }
    with: { reference: plain, column: solids }
  stats_voids:
    kind: summary
    inputs: { pg: quality_pg.scores, plain: quality_plain.scores }
    with: { reference: plain, column: voids }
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
  hist.figure: results/components/histogram.png
  hist.svg: results/components/histogram.svg
  hist.bins: results/components/bins.parquet
  stats.summary: results/components/summary.parquet
  stats_solids.summary: results/components/summary_solids.parquet
  stats_voids.summary: results/components/summary_voids.parquet
  quality_pg.scores: results/components/scores_pg.parquet
  quality_plain.scores: results/components/scores_plain.parquet
  render_pg.figure: results/components/samples_pg.png
  render_plain.figure: results/components/samples_plain.png
  curves.figure: results/components/curves.png
  curves.svg: results/components/curves.svg
  pg.log: results/components/log_pg.parquet
  plain.log: results/components/log_plain.parquet
