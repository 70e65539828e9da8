# The visuomotor system (specs/visuomotor.md, seed 001) at the largest scale sized for one
# session on a 2-core CPU: the seed's success table (benign, with disturbances, with the RL
# sampling module, with the BiLSTM variant), the task-focused policy against the same policy
# without the attention mask, and the GAN variants of the VAE-GAN (loss curves and the success
# each gives).
#
#   pipeline run pipelines/visuomotor.yaml           # results in results/visuomotor/
#   pipeline dag pipelines/visuomotor.yaml           # the variant sweep grouped by stage
#
# Scale (the spec's networks are d = 1 at 64×64; this file is smaller, see the README's
# "Visuomotor policy" for what was measured): 4 demonstrations per task, object and colour (240
# of 40 frames, a quarter of them with a physical disturbance the expert recovers from) at
# 64×64; the VAE-GANs at half the spec's channels with the spec's 64-value latent, 1,000
# iterations each; the motor networks at the spec's size (3 × 64 LSTMs, 32 components), 3,000
# iterations; 20 closed-loop episodes per task, object and condition.
name: visuomotor
seed: 1
stages:
  demos:
    kind: pick_sim
    with: { demos_per_pair: 4, resolution: 64, disturbed: 0.25 }

  vaegan:
    # The seed's best: SAGAN, with the teacher's attention.
    kind: train_vaegan
    inputs: { demos: demos.demos }
    with: { gan: sagan, attention: teacher, width: 0.5, iterations: 1000, batch_size: 16 }
  vaegan_none:
    # The baseline: the same network with no attention mask.
    kind: train_vaegan
    inputs: { demos: demos.demos }
    with: { gan: sagan, attention: none, width: 0.5, iterations: 1000, batch_size: 16 }
  vaegan_variant:
    # The seed's GAN comparison: every other variant, same data, iterations and widths.
    kind: train_vaegan
    matrix: { gan: [acgan, sngan, wgan_gp, dragan, cramer, fisher] }
    inputs: { demos: demos.demos }
    with: { gan: "${matrix.gan}", attention: teacher, width: 0.5, iterations: 1000, batch_size: 16 }

  latents:
    kind: encode
    inputs: { checkpoint: vaegan.checkpoint, demos: demos.demos }
  latents_none:
    kind: encode
    inputs: { checkpoint: vaegan_none.checkpoint, demos: demos.demos }
  latents_variant:
    kind: encode
    inputs: { checkpoint: vaegan_variant.checkpoint, demos: demos.demos }

  motor:
    kind: train_motor
    inputs: { latents: latents.latents, demos: demos.demos }
    with: { iterations: 3000, batch_size: 16, window: 20 }
  motor_bilstm:
    kind: train_motor
    inputs: { latents: latents.latents, demos: demos.demos }
    with: { cell: bilstm_attention, iterations: 3000, batch_size: 16, window: 20 }
  motor_none:
    kind: train_motor
    inputs: { latents: latents_none.latents, demos: demos.demos }
    with: { iterations: 3000, batch_size: 16, window: 20 }
  motor_variant:
    kind: train_motor
    inputs: { latents: latents_variant.latents, demos: demos.demos }
    with: { iterations: 3000, batch_size: 16, window: 20 }

  sampler:
    kind: train_rl_sampler
    inputs: { encoder: vaegan.checkpoint, motor: motor.checkpoint }
    with: { iterations: 40, episodes: 16 }

  success:
    kind: evaluate_policy
    inputs: { encoder: vaegan.checkpoint, motor: motor.checkpoint }
  success_rl:
    kind: evaluate_policy
    inputs: { encoder: vaegan.checkpoint, motor: motor.checkpoint, sampler: sampler.checkpoint }
  success_bilstm:
    kind: evaluate_policy
    inputs: { encoder: vaegan.checkpoint, motor: motor_bilstm.checkpoint }
  success_none:
    kind: evaluate_policy
    inputs: { encoder: vaegan_none.checkpoint, motor: motor_none.checkpoint }
  success_variant:
    kind: evaluate_policy
    inputs: { encoder: vaegan_variant.checkpoint, motor: motor_variant.checkpoint }
    with: { conditions: [benign] }
  success_expert:
    kind: evaluate_policy
    with: { policy: expert }

outputs:
  success.success: results/visuomotor/success_teacher.parquet
  success_rl.success: results/visuomotor/success_rl.parquet
  success_bilstm.success: results/visuomotor/success_bilstm.parquet
  success_none.success: results/visuomotor/success_none.parquet
  success_variant.success[*]: results/visuomotor/success_variants.parquet
  success_expert.success: results/visuomotor/success_expert.parquet
  vaegan.log: results/visuomotor/log_vaegan.parquet
  vaegan_none.log: results/visuomotor/log_vaegan_none.parquet
  vaegan_variant.log[*]: results/visuomotor/log_vaegan_variants.parquet
  motor.log: results/visuomotor/log_motor.parquet
  sampler.log: results/visuomotor/log_sampler.parquet
