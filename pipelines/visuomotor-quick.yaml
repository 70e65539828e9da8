# The visuomotor system (specs/visuomotor.md, seed 001) scaled down to minutes on a 2-core CPU:
# expert demonstrations in pick_sim, the VAE-GAN (sagan) with the teacher's attention and
# without it (the baseline), the latents of every frame, the motor network on each, and
# closed-loop success of the learned policies (with and without attention, and the BiLSTM
# variant, and with the RL sampling module) and of the scripted expert (the reference) per
# task, object and condition.
#
#   pipeline run pipelines/visuomotor-quick.yaml     # results in results/visuomotor-quick/
#   pipeline run pipelines/visuomotor-quick.yaml     # again: nothing runs
#
# Far smaller than the seed: one demonstration per task, object and colour (60 of 40 frames)
# at 32×32, the networks at a quarter of the spec's channels, a few hundred iterations. The
# figures: reconstructions (masked and full) of both VAE-GANs, their loss curves over the same
# iterations, and the success tables as bars.
name: visuomotor-quick
seed: 1
stages:
  demos:
    kind: pick_sim
    with: { demos_per_pair: 1, resolution: 32 }

  vaegan:
    kind: train_vaegan
    inputs: { demos: demos.demos }
    with: { gan: sagan, attention: teacher, width: 0.25, latent: 32, iterations: 200, batch_size: 16 }
  vaegan_none:
    # The baseline: the same network with no attention mask.
    kind: train_vaegan
    inputs: { demos: demos.demos }
    with: { gan: sagan, attention: none, width: 0.25, latent: 32, iterations: 200, batch_size: 16 }

  latents:
    kind: encode
    inputs: { checkpoint: vaegan.checkpoint, demos: demos.demos }
  latents_none:
    kind: encode
    inputs: { checkpoint: vaegan_none.checkpoint, demos: demos.demos }

  motor:
    kind: train_motor
    inputs: { latents: latents.latents, demos: demos.demos }
    with: { iterations: 300, batch_size: 16, window: 20 }
  motor_bilstm:
    # The seed's BiLSTM variant: attention over the last 8 latents.
    kind: train_motor
    inputs: { latents: latents.latents, demos: demos.demos }
    with: { cell: bilstm_attention, iterations: 300, batch_size: 16, window: 20 }
  motor_none:
    kind: train_motor
    inputs: { latents: latents_none.latents, demos: demos.demos }
    with: { iterations: 300, batch_size: 16, window: 20 }

  sampler:
    # The RL sampling module: REINFORCE on when to sample the mixture away from its mode,
    # in episodes with a physical disturbance.
    kind: train_rl_sampler
    inputs: { encoder: vaegan.checkpoint, motor: motor.checkpoint }
    with: { iterations: 10, episodes: 12 }

  success:
    kind: evaluate_policy
    inputs: { encoder: vaegan.checkpoint, motor: motor.checkpoint }
    with: { episodes: 5 }
  success_rl:
    kind: evaluate_policy
    inputs: { encoder: vaegan.checkpoint, motor: motor.checkpoint, sampler: sampler.checkpoint }
    with: { episodes: 5 }
  success_bilstm:
    kind: evaluate_policy
    inputs: { encoder: vaegan.checkpoint, motor: motor_bilstm.checkpoint }
    with: { episodes: 5 }
  success_none:
    kind: evaluate_policy
    inputs: { encoder: vaegan_none.checkpoint, motor: motor_none.checkpoint }
    with: { episodes: 5 }
  success_expert:
    kind: evaluate_policy
    with: { policy: expert, episodes: 5, resolution: 32 }

  # The figures.
  reconstructions:
    kind: vaegan_figures
    inputs: { demos: demos.demos, teacher: vaegan.checkpoint, none: vaegan_none.checkpoint }
    with:
      title: "VAE-GAN reconstructions of demonstration frames (posterior mean, eval mode)"
      order: [teacher, none]
      labels:
        teacher: "attention: teacher"
        none: "attention: none, channels 0-2 trained on the whole frame"
  curves:
    kind: training_curves
    inputs: { teacher: vaegan.log, none: vaegan_none.log }
    with:
      title: "VAE-GAN losses: teacher attention against none (same iterations)"
      moving_average: 10
      order: [teacher, none]
      labels: { teacher: "sagan, attention: teacher", none: "sagan, attention: none" }
  success_figure:
    kind: success_figure
    inputs:
      teacher: success.success
      none: success_none.success
      bilstm: success_bilstm.success
      rl: success_rl.success
      expert: success_expert.success
    with:
      title: "Closed-loop success per object (successes/episodes over each bar)"
      order: [teacher, none, bilstm, rl, expert]
      labels:
        teacher: "attention, LSTM"
        none: "no attention, LSTM"
        bilstm: "attention, BiLSTM"
        rl: "attention, LSTM, RL module"
        expert: "scripted expert"

outputs:
  reconstructions.reconstructions: results/visuomotor-quick/reconstructions.png
  curves.figure: results/visuomotor-quick/curves.png
  curves.svg: results/visuomotor-quick/curves.svg
  success_figure.figure: results/visuomotor-quick/success.png
  success_figure.svg: results/visuomotor-quick/success.svg
  success.success: results/visuomotor-quick/success_teacher.parquet
  success_bilstm.success: results/visuomotor-quick/success_bilstm.parquet
  success_rl.success: results/visuomotor-quick/success_rl.parquet
  success_none.success: results/visuomotor-quick/success_none.parquet
  success_expert.success: results/visuomotor-quick/success_expert.parquet
  vaegan.log: results/visuomotor-quick/log_vaegan.parquet
  vaegan_none.log: results/visuomotor-quick/log_vaegan_none.parquet
  motor.log: results/visuomotor-quick/log_motor.parquet
  motor_none.log: results/visuomotor-quick/log_motor_none.parquet
  sampler.log: results/visuomotor-quick/log_sampler.parquet
