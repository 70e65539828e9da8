//! The 3D-DCGAN of *Adversarial Object Generation* (Jiang et al.) on candle: generator and
//! discriminator of the paper with configurable sizes, 5-D batch norm, minibatch
//! discrimination, training, the policy-gradient finetune (the paper's Algorithm 1), sampling,
//! and safetensors checkpoints that resume exactly.
//!
//! The 3-D (transposed) convolutions come from the `conv3d` crate; what every trained model
//! shares (seeded streams and initialization by variable name, Adam, the stable BCE,
//! safetensors writing, the resumable driver) from the `train` crate, re-exported here as
//! [`rng`], [`adam`] and [`loss`].
//!
//! # Checkpoint tensors
//!
//! A checkpoint is a safetensors file of f32 tensors (shapes for the paper's model,
//! [`Architecture::paper`]; `L = log2(resolution/4)` layers, `g`/`d` the width lists):
//!
//! | name | shape |
//! |---|---|
//! | `generator.fc.weight`, `generator.fc.bias` | (64·g₀, z_dim) = (16384, 200), (16384) |
//! | `generator.bn{i}.{weight,bias,running_mean,running_var}`, i = 0…L−1 | (gᵢ) |
//! | `generator.deconv{i}.weight`, i = 1…L−1 (transposed conv, PyTorch layout Cin, Cout, k³) | (gᵢ₋₁, gᵢ, 4, 4, 4) |
//! | `generator.deconv{L}.weight`, `generator.deconv{L}.bias` | (g_{L−1}, 1, 4, 4, 4), (1) |
//! | `discriminator.conv{i}.weight`, i = 1…L (Cout, Cin, k³) | (dᵢ₋₁, dᵢ₋₂ or 1, 4, 4, 4) |
//! | `discriminator.bn{i}.{weight,bias,running_mean,running_var}` | (dᵢ₋₁) |
//! | `discriminator.conv1.bias` (only without first-layer batch norm) | (d₀) |
//! | `discriminator.mbd.theta`, `.log_scale`, `.bias` | (A, B, C) = (16384, 100, 5), (B, C), (B) |
//! | `discriminator.fc.weight`, `discriminator.fc.bias` | (1, A + B), (1) |
//! | `adam.m.<name>`, `adam.v.<name>` for every learned tensor above | as the tensor |
//!
//! `weight`/`bias` of a batch norm are γ/β. The metadata holds `format` (`pipeline-gan/1`),
//! `architecture` (the [`Architecture`] as JSON), `iteration` (training iterations done),
//! `adam.generator.step` and `adam.discriminator.step` (optimizer updates done; the
//! discriminator's can be fewer because of the accuracy gate) and `seed`.
//! [`Architecture::tensor_shapes`] lists the model tensors for any architecture.

pub mod arch;
pub mod checkpoint;
pub mod data;
pub mod mbd;
pub mod model;
pub mod pg;
pub mod surrogate;
pub mod trainer;

use ::train::cpu;
pub use ::train::{adam, batchnorm, loss, rng};

pub use arch::Architecture;
pub use candle_core::Device;
pub use checkpoint::Checkpoint;
pub use data::Dataset;
pub use pg::{
    DLoss, DUpdate, PgOptions, PgState, QualityMode, Scored, SurrogateOptions, SurrogateUse,
    Weights,
};
pub use surrogate::{Surrogate, SurrogateConfig};
pub use trainer::{LogRow, Objective, TrainConfig, Trainer};

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum GanError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error("invalid architecture: {0}")]
    Architecture(String),
    #[error("the checkpoint's architecture {checkpoint} differs from the requested {requested}")]
    ArchitectureMismatch { checkpoint: String, requested: String },
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    #[error("data: {0}")]
    Data(String),
    #[error("non-finite {what} at iteration {iteration}; training stopped")]
    NonFinite { what: &'static str, iteration: u64 },
}

impl From<::train::Error> for GanError {
    fn from(e: ::train::Error) -> Self {
        match e {
            ::train::Error::Candle(e) => GanError::Candle(e),
            ::train::Error::Checkpoint(m) => GanError::Checkpoint(m),
        }
    }
}

pub type Result<T> = std::result::Result<T, GanError>;
