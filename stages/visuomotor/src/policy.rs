//! The learned policy in closed loop (`specs/visuomotor.md`, "Evaluation"): each frame goes
//! through the VAE-GAN's encoder (the posterior mean, evaluation mode), the latent with the
//! command's task, object and colour one-hots through one step of the motor network, and the
//! mean of the mixture's most probable component is the next frame's joint targets.
//!
//! The policy reads only the image and the command, never the world state; a motor network
//! trained with proprioception also reads the arm's joints at the frame (as a robot reads its
//! encoders) and gives the change to the next frame's targets.

use candle_core::{Device, Result, Tensor};

use crate::model::net::{MotorNet, Rollout};
use crate::model::vaegan::data::FrameSet;
use crate::model::vaegan::layers::Pass;
use crate::model::vaegan::VaeGan;
use crate::sampler::Sampling;
use crate::sim::arm::Joints;
use crate::sim::objects::{Color, ObjectKind};
use crate::sim::runner::{Observation, Policy};
use crate::sim::task::{Task, TaskKind};

/// Values of the command's one-hots after the latent: tasks, objects, colours.
pub const ONE_HOTS: usize = TaskKind::ALL.len() + ObjectKind::ALL.len() + Color::ALL.len();

/// The one-hots of a task: task kind, object, colour.
pub fn one_hots(task: &Task) -> [f32; ONE_HOTS] {
    one_hots_of(task.kind(), task.object(), task.color())
}

/// The one-hots of a task kind, object and colour.
pub fn one_hots_of(kind: TaskKind, object: ObjectKind, colour: Color) -> [f32; ONE_HOTS] {
    let mut hot = [0f32; ONE_HOTS];
    let (t, o) = (TaskKind::ALL.len(), ObjectKind::ALL.len());
    hot[TaskKind::ALL.iter().position(|&k| k == kind).expect("listed")] = 1.0;
    hot[t + ObjectKind::ALL.iter().position(|&k| k == object).expect("listed")] = 1.0;
    hot[t + o + Color::ALL.iter().position(|&c| c == colour).expect("listed")] = 1.0;
    hot
}

/// The motor network's input at one frame: the latent `z`, then the arm's joints when it reads
/// them (proprioception), then the command's one-hots. Training data and the policy in the
/// loop both build it here.
pub fn motor_input(z: &[f32], joints: Option<&Joints>, hot: &[f32; ONE_HOTS]) -> Vec<f32> {
    let mut x = Vec::with_capacity(z.len() + 7 + ONE_HOTS);
    x.extend_from_slice(z);
    if let Some(j) = joints {
        x.extend_from_slice(j);
    }
    x.extend_from_slice(hot);
    x
}

/// Values of [`motor_input`] for a latent of `latent` values.
pub fn motor_input_len(latent: usize, proprioception: bool) -> usize {
    latent + if proprioception { 7 } else { 0 } + ONE_HOTS
}

/// Encoder and motor network acting in the loop for one episode's task.
pub struct LearnedPolicy<'a> {
    pub vaegan: &'a mut VaeGan,
    pub motor: &'a MotorNet,
    hot: [f32; ONE_HOTS],
    /// Whether the motor network reads the joints and predicts their change.
    proprioception: bool,
    /// The encoder's command input: object then colour one-hots.
    encoder_hot: Tensor,
    memory: Rollout,
    device: Device,
    /// The RL sampling module, when it acts (else every frame takes the mixture's mode).
    pub sampling: Option<Sampling>,
    /// The first error of the episode (the arm then holds still).
    pub error: Option<String>,
}

impl<'a> LearnedPolicy<'a> {
    /// The policy of `vaegan`'s encoder and `motor` (trained with `proprioception` or not)
    /// for `task`.
    pub fn new(
        vaegan: &'a mut VaeGan,
        motor: &'a MotorNet,
        proprioception: bool,
        task: &Task,
    ) -> Result<Self> {
        let device = vaegan.opt_eg.vars[0].1.device().clone();
        let hot = one_hots(task);
        let t = TaskKind::ALL.len();
        let encoder_hot = Tensor::from_vec(hot[t..].to_vec(), (1, ONE_HOTS - t), &device)?;
        let want = motor_input_len(vaegan.config.latent, proprioception);
        if motor.config().input != want {
            candle_core::bail!(
                "the motor network takes {} inputs, the encoder and command give {want}",
                motor.config().input,
            );
        }
        let memory = motor.rollout(1)?;
        Ok(Self {
            vaegan,
            motor,
            hot,
            proprioception,
            encoder_hot,
            memory,
            device,
            sampling: None,
            error: None,
        })
    }

    /// The same policy with the RL sampling module deciding each frame's component.
    pub fn with_sampling(self, sampling: Sampling) -> Self {
        Self { sampling: Some(sampling), ..self }
    }

    fn next(&mut self, obs: &Observation) -> Result<Joints> {
        let s = self.vaegan.config.resolution;
        let frame = FrameSet::to_tensor(obs.image, 1, s, &self.device)?;
        let (mu, _) = self.vaegan.encoder.forward(&frame, &self.encoder_hot, Pass::EVAL)?;
        let z = mu.flatten_all()?.to_vec1::<f32>()?;
        let own = self.proprioception.then_some(&obs.joints);
        let x = motor_input(&z, own, &self.hot);
        let x = Tensor::from_vec(x, (1, self.motor.config().input), &self.device)?;
        let mixture = self.motor.step(&x, &mut self.memory)?;
        let out = match self.sampling.as_mut() {
            None => mixture.mode()?.flatten_all()?.to_vec1::<f32>()?,
            Some(sampling) => {
                let weights = candle_nn::ops::softmax_last_dim(&mixture.logits)?;
                let k = sampling.choose(&z, &weights.flatten_all()?.to_vec1::<f32>()?);
                mixture.means.get(0)?.get(k)?.to_vec1::<f32>()?
            }
        };
        let mut joints: Joints = out
            .try_into()
            .map_err(|_| candle_core::Error::msg("the motor network gives 7 joints"))?;
        if self.proprioception {
            for (j, now) in joints.iter_mut().zip(obs.joints) {
                *j += now;
            }
        }
        Ok(joints)
    }
}

impl Policy for LearnedPolicy<'_> {
    fn act(&mut self, obs: &Observation) -> Joints {
        if self.error.is_some() {
            return obs.joints;
        }
        match self.next(obs) {
            Ok(j) if j.iter().all(|v| v.is_finite()) => j,
            Ok(j) => {
                self.error = Some(format!("frame {}: non-finite joints {j:?}", obs.t));
                obs.joints
            }
            Err(e) => {
                self.error = Some(format!("frame {}: {e}", obs.t));
                obs.joints
            }
        }
    }
}
