//! The learned policy in closed loop (`specs/visuomotor.md`, "Evaluation"): each frame goes
//! through the VAE-GAN's encoder (the posterior mean, evaluation mode), the latent with the
//! command's task, object and colour one-hots through one step of the motor network, and the
//! mean of the mixture's most probable component is the next frame's joint targets.
//!
//! The policy reads only the image and the command, never the world state.

use candle_core::{Device, Result, Tensor};

use crate::model::net::{MotorNet, Rollout};
use crate::model::vaegan::data::FrameSet;
use crate::model::vaegan::layers::Pass;
use crate::model::vaegan::VaeGan;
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

/// Encoder and motor network acting in the loop for one episode's task.
pub struct LearnedPolicy<'a> {
    pub vaegan: &'a mut VaeGan,
    pub motor: &'a MotorNet,
    hot: [f32; ONE_HOTS],
    /// The encoder's command input: object then colour one-hots.
    encoder_hot: Tensor,
    memory: Rollout,
    device: Device,
    /// The first error of the episode (the arm then holds still).
    pub error: Option<String>,
}

impl<'a> LearnedPolicy<'a> {
    pub fn new(vaegan: &'a mut VaeGan, motor: &'a MotorNet, task: &Task) -> Result<Self> {
        let device = vaegan.opt_eg.vars[0].1.device().clone();
        let hot = one_hots(task);
        let t = TaskKind::ALL.len();
        let encoder_hot = Tensor::from_vec(hot[t..].to_vec(), (1, ONE_HOTS - t), &device)?;
        if motor.config().input != vaegan.config.latent + ONE_HOTS {
            candle_core::bail!(
                "the motor network takes {} inputs, the encoder gives {} + {ONE_HOTS}",
                motor.config().input,
                vaegan.config.latent
            );
        }
        let memory = motor.rollout(1)?;
        Ok(Self { vaegan, motor, hot, encoder_hot, memory, device, error: None })
    }

    fn next(&mut self, obs: &Observation) -> Result<Joints> {
        let s = self.vaegan.config.resolution;
        let frame = FrameSet::to_tensor(obs.image, 1, s, &self.device)?;
        let (mu, _) = self.vaegan.encoder.forward(&frame, &self.encoder_hot, Pass::EVAL)?;
        let hot = Tensor::from_vec(self.hot.to_vec(), (1, ONE_HOTS), &self.device)?;
        let x = Tensor::cat(&[&mu, &hot], 1)?;
        let joints =
            self.motor.step(&x, &mut self.memory)?.mode()?.flatten_all()?.to_vec1::<f32>()?;
        joints.try_into().map_err(|_| candle_core::Error::msg("the motor network gives 7 joints"))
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
