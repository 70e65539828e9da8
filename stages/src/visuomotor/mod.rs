//! The visuomotor family (`specs/visuomotor.md`, seed 001): the stage kind `pick_sim` and the
//! artifact `demos`. The simulator itself lives in the `visuomotor` crate; these files are the
//! adapters to tables.

pub mod demos;
pub mod pick_sim;
