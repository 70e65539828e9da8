//! The `conv3d` crate.
