//! pick_sim's acceptance tests (`specs/visuomotor.md`, "Data" and "Evaluation"): the expert's
//! success, the world's invariants, disturbances and determinism.

mod expert;
mod world;
