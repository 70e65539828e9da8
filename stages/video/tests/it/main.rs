//! Tests of the video crate: metrics against scikit-image's numbers, the simulator's
//! invariants and determinism.

mod sim;
mod skimage_fixture;
