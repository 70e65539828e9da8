//! The visuomotor family (`specs/visuomotor.md`, seed 001): the stage kinds `pick_sim` and
//! `train_vaegan`, and the artifact `demos`. The simulator itself lives in the `visuomotor` crate; these files are the
//! adapters to tables.

pub mod demos;
pub mod pick_sim;
pub mod train_vaegan;
