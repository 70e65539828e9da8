//! The video-prediction family (`specs/video.md`, seed 003): the stage kinds `push_sim` and
//! `video_metrics` and the artifacts `frames`, `predictions` and `metrics`. The simulator and the
//! metrics themselves live in the `video` crate; these files are the adapters to tables.

pub mod frames;
pub mod metrics;
pub mod predictions;
pub mod push_sim;
pub mod video_figures;
pub mod video_metrics;
