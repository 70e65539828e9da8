# The video system's experiments (specs/video.md, seed 003) at the largest scale we run on one
# CPU machine: the single-frame DNA GAN (L2 + adversarial against the L2 ablation, figure 4,
# with the action probes of figures 5 and 6), the multi-frame CDNA and DNA GANs (figure 7), on
# 512 simulated training sequences, scored on test_seen and test_novel (128 each) against the
# identity baseline. Widths are fractions of the spec's channels (README, "Video prediction",
# says which runs were recorded and how long they took); `--set single.width=1` and so on give
# the spec's networks on a GPU (`device: cuda`).
#
#   pipeline run pipelines/video.yaml     # results in results/video/
name: video
seed: 3
stages:
  train:
    kind: push_sim
    with: { sequences: 512, split: train }
  test_seen:
    kind: push_sim
    with: { sequences: 128, split: test_seen }
  test_novel:
    kind: push_sim
    with: { sequences: 128, split: test_novel }

  single:
    kind: train_video_gan
    inputs: { frames: train.frames }
    with: { model: single_dna, width: 0.5, iterations: 3000, batch_size: 16 }
  single_l2:
    # The ablation: the same generator and draws with λ_adv = 0 (no discriminator).
    kind: train_video_gan
    inputs: { frames: train.frames }
    with: { model: single_dna, width: 0.5, iterations: 3000, batch_size: 16, adv: 0 }
  cdna:
    kind: train_video_gan
    inputs: { frames: train.frames }
    with: { model: multi_cdna, width: 0.25, iterations: 2000, batch_size: 16 }
  cdna_l2:
    kind: train_video_gan
    inputs: { frames: train.frames }
    with: { model: multi_cdna, width: 0.25, iterations: 2000, batch_size: 16, adv: 0 }
  dna:
    kind: train_video_gan
    inputs: { frames: train.frames }
    with: { model: multi_dna, width: 0.25, iterations: 2000, batch_size: 16 }

  # Single-frame: 6 recursive steps from frame 6 (true, reversed and doubled actions).
  pred_single_seen:
    kind: predict_video
    inputs: { checkpoint: single.checkpoint, frames: test_seen.frames }
  pred_single_l2_seen:
    kind: predict_video
    inputs: { checkpoint: single_l2.checkpoint, frames: test_seen.frames }
    with: { name: single_dna_l2, probes: [true] }
  pred_single_novel:
    kind: predict_video
    inputs: { checkpoint: single.checkpoint, frames: test_novel.frames }
    with: { probes: [true] }
  # Multi-frame: frames 4 and 6 observed, 4 predicted.
  pred_cdna_seen:
    kind: predict_video
    inputs: { checkpoint: cdna.checkpoint, frames: test_seen.frames }
  pred_cdna_l2_seen:
    kind: predict_video
    inputs: { checkpoint: cdna_l2.checkpoint, frames: test_seen.frames }
    with: { name: multi_cdna_l2 }
  pred_dna_seen:
    kind: predict_video
    inputs: { checkpoint: dna.checkpoint, frames: test_seen.frames }

  metrics_single:
    kind: video_metrics
    inputs:
      frames: test_seen.frames
      adv: pred_single_seen.predictions
      l2: pred_single_l2_seen.predictions
  metrics_multi:
    kind: video_metrics
    inputs:
      frames: test_seen.frames
      cdna: pred_cdna_seen.predictions
      cdna_l2: pred_cdna_l2_seen.predictions
      dna: pred_dna_seen.predictions
  metrics_novel:
    kind: video_metrics
    inputs: { frames: test_novel.frames, adv: pred_single_novel.predictions }

  figures_single:
    # The seed's figure 4 (SSIM and PSNR per step against identity), strips and GIF of truth over
    # both single-frame models, and figures 5 and 6 (the probes).
    kind: video_figures
    inputs:
      metrics: metrics_single.metrics
      frames: test_seen.frames
      adv: pred_single_seen.predictions
      l2: pred_single_l2_seen.predictions
    with: { title: "Single-frame DNA GAN on test_seen" }
  figures_multi:
    # The seed's figure 7: the multi-frame models at steps 1-4, strips and GIF.
    kind: video_figures
    inputs:
      metrics: metrics_multi.metrics
      frames: test_seen.frames
      cdna: pred_cdna_seen.predictions
      cdna_l2: pred_cdna_l2_seen.predictions
      dna: pred_dna_seen.predictions
    with: { title: "Multi-frame GANs on test_seen" }

  curves:
    kind: training_curves
    inputs: { single: single.log, single_l2: single_l2.log, cdna: cdna.log, cdna_l2: cdna_l2.log, dna: dna.log }
    with: { moving_average: 20, title: "Video GANs: training losses" }
outputs:
  metrics_single.metrics: results/video/metrics_single.parquet
  metrics_multi.metrics: results/video/metrics_multi.parquet
  metrics_novel.metrics: results/video/metrics_novel.parquet
  pred_single_seen.predictions: results/video/predictions_single.parquet
  pred_single_seen.states: results/video/states_single.parquet
  test_seen.frames: results/video/frames_test_seen.parquet
  pred_cdna_seen.predictions: results/video/predictions_cdna.parquet
  pred_cdna_l2_seen.predictions: results/video/predictions_cdna_l2.parquet
  single.log: results/video/log_single.parquet
  curves.figure: results/video/curves.png
  figures_single.curves: results/video/single_curves.png
  figures_single.curves_svg: results/video/single_curves.svg
  figures_single.strips: results/video/single_strips.png
  figures_single.probes: results/video/single_probes.png
  figures_single.gif: results/video/single_strips.gif
  figures_multi.curves: results/video/multi_curves.png
  figures_multi.curves_svg: results/video/multi_curves.svg
  figures_multi.strips: results/video/multi_strips.png
  figures_multi.gif: results/video/multi_strips.gif
