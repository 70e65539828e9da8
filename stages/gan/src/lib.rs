//! The `gan` crate.
