//! What every trained model of the pipeline needs, whatever it models: seeded random streams
//! and initialization keyed by variable names, Adam with its state, the stable binary
//! cross-entropy on logits, safetensors checkpoints whose bytes depend only on their content,
//! and the resumable training driver.
//!
//! The crate knows candle and nothing of voxels, frames, the engine, Arrow or the cache: the
//! models (`gan`, the video and visuomotor models) build on it, and the stage kinds connect its
//! [`driver::Host`] to the engine's context.
//!
//! *Determinism:* every random number comes from [`rng::stream`] (ChaCha8 keyed by blake3 over
//! the stage seed, a stream name and an index), so a run is a function of its seed and
//! iteration counts, never of the thread count; [`checkpoint::to_bytes`] writes a sorted header,
//! so the same state is the same bytes; [`driver::drive`] resumes an interrupted run to the
//! outputs an uninterrupted one gives.

pub mod adam;
pub mod batchnorm;
pub mod bias_act;
pub mod checkpoint;
pub mod cpu;
pub mod driver;
pub mod gradcheck;
pub mod init;
pub mod loss;
pub mod math;
pub mod rng;

pub use adam::{Adam, AdamConfig};
pub use batchnorm::Mode;
pub use init::Init;

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// A checkpoint that cannot be read or does not fit (the message says which tensor or key).
    #[error("{0}")]
    Checkpoint(String),
}

pub type Result<T> = std::result::Result<T, Error>;
