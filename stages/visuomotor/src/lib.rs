//! The third system (`specs/visuomotor.md`, seed 001): a task-focused visuomotor policy learned
//! from demonstrations. A VAE-GAN encodes a frame and a text command into a latent; a recurrent
//! motor network with a mixture-density output turns the latents into the next joint angles;
//! the policy runs in closed loop in `pick_sim`, the pushing world of the video system with a
//! gripper and a lift.
//!
//! - [`nn`]: the building blocks the models add to `train`: an LSTM cell with layer norm, the
//!   mixture density network's negative log-likelihood, spectral normalization and the
//!   self-attention block.
//! - [`sim`]: `pick_sim`, its tasks, scripted expert and closed-loop runs.
//! - [`model`]: the VAE-GAN, the motor network and their training; [`policy`]: both acting in
//!   the loop; [`sampler`]: the RL sampling module that decides when the motor network's
//!   mixture is sampled away from its mode.

pub mod model;
pub mod nn;
pub mod policy;
pub mod sampler;
pub mod sim;
#[cfg(test)]
mod testing;
