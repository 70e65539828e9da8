//! The `grasp` crate.
