//! The domain code of the video-prediction system (`specs/video.md`, seed 003): the pushing
//! simulator behind the `push_sim` stage kind ([`sim`]), the video GANs behind `train_video_gan`
//! and `predict_video` ([`model`]) and the image metrics behind `video_metrics` ([`metrics`]).
//!
//! Like the other domain crates it knows nothing of the engine, Arrow or the cache: the stage
//! kinds in `stages/src/video/` turn its plain Rust results into tables.

pub mod metrics;
pub mod model;
pub mod sim;
