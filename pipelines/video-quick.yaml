# The video system (specs/video.md, seed 003) scaled down to minutes on a 2-core CPU: pushing
# videos from the simulator, the single-frame DNA GAN (L2 + adversarial, and the L2 ablation),
# the multi-frame CDNA GAN (and its L2 ablation) and the multi-frame DNA GAN, their predictions
# on test_seen and test_novel, PSNR/SSIM against the identity baseline, and the figures.
#
#   pipeline run pipelines/video-quick.yaml     # results in results/video-quick/
#   pipeline run pipelines/video-quick.yaml     # again: nothing runs
#
# Smaller than the seed: 96 training sequences, networks at a quarter (single-frame) and an
# eighth (multi-frame) of the spec's channels, a few hundred iterations at batch 8.
name: video-quick
seed: 3
stages:
  train:
    kind: push_sim
    with: { sequences: 96, split: train }
  test_seen:
    kind: push_sim
    with: { sequences: 24, split: test_seen }
  test_novel:
    kind: push_sim
    with: { sequences: 24, split: test_novel }

  single:
    kind: train_video_gan
    inputs: { frames: train.frames }
    with: { model: single_dna, width: 0.25, iterations: 300, batch_size: 8 }
  single_l2:
    # The ablation: the same generator and draws with λ_adv = 0 (no discriminator).
    kind: train_video_gan
    inputs: { frames: train.frames }
    with: { model: single_dna, width: 0.25, iterations: 300, batch_size: 8, adv: 0 }
  cdna:
    kind: train_video_gan
    inputs: { frames: train.frames }
    with: { model: multi_cdna, width: 0.125, iterations: 150, batch_size: 8 }
  cdna_l2:
    kind: train_video_gan
    inputs: { frames: train.frames }
    with: { model: multi_cdna, width: 0.125, iterations: 150, batch_size: 8, adv: 0 }
  dna:
    kind: train_video_gan
    inputs: { frames: train.frames }
    with: { model: multi_dna, width: 0.125, iterations: 150, batch_size: 8 }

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
    with: { moving_average: 20, title: "Video GANs: training losses (quick run)" }
outputs:
  metrics_single.metrics: results/video-quick/metrics_single.parquet
  metrics_multi.metrics: results/video-quick/metrics_multi.parquet
  metrics_novel.metrics: results/video-quick/metrics_novel.parquet
  pred_single_seen.predictions: results/video-quick/predictions_single.parquet
  pred_single_seen.states: results/video-quick/states_single.parquet
  test_seen.frames: results/video-quick/frames_test_seen.parquet
  pred_cdna_seen.predictions: results/video-quick/predictions_cdna.parquet
  pred_cdna_l2_seen.predictions: results/video-quick/predictions_cdna_l2.parquet
  single.log: results/video-quick/log_single.parquet
  curves.figure: results/video-quick/curves.png
  figures_single.curves: results/video-quick/single_curves.png
  figures_single.curves_svg: results/video-quick/single_curves.svg
  figures_single.strips: results/video-quick/single_strips.png
  figures_single.probes: results/video-quick/single_probes.png
  figures_single.gif: results/video-quick/single_strips.gif
  figures_multi.curves: results/video-quick/multi_curves.png
  figures_multi.curves_svg: results/video-quick/multi_curves.svg
  figures_multi.strips: results/video-quick/multi_strips.png
  figures_multi.gif: results/video-quick/multi_strips.gif
