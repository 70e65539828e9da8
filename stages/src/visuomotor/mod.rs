//! The visuomotor family (`specs/visuomotor.md`, seed 001): the stage kinds `pick_sim`,
//! `train_vaegan`, `encode` and `train_motor`, and the artifacts `demos` and `latents`. The simulator itself lives in the `visuomotor` crate; these files are the
//! adapters to tables.

pub mod demos;
pub mod motor;
pub mod pick_sim;
pub mod train_vaegan;
