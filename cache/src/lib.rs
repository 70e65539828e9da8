//! The `cache` crate.
