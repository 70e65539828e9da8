//! The GAN's checkpoint (tensor names in the crate documentation), a safetensors file written
//! by `train::checkpoint` (sorted header, so the same state always gives the same bytes).

use std::collections::BTreeMap;

use train::checkpoint as st;

use crate::arch::Architecture;
use crate::{GanError, Result};

/// The value of the `format` metadata key.
pub const FORMAT: &str = "pipeline-gan/1";

/// A training state in host memory.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    pub architecture: Architecture,
    /// Training iterations done.
    pub iteration: u64,
    /// The seed of the run that wrote it (informative; a resumed run uses its own seed).
    pub seed: u64,
    /// Adam updates done by the generator's and the discriminator's optimizer.
    pub generator_steps: u64,
    pub discriminator_steps: u64,
    /// Every tensor by name: shape and f32 values.
    pub tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

fn bad(message: impl Into<String>) -> GanError {
    GanError::Checkpoint(message.into())
}

impl Checkpoint {
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let arch = serde_json::to_string(&self.architecture).map_err(|e| bad(e.to_string()))?;
        let progress = st::Progress {
            iteration: self.iteration,
            seed: self.seed,
            generator_steps: self.generator_steps,
            discriminator_steps: self.discriminator_steps,
        };
        Ok(st::write_training(&self.tensors, FORMAT, arch, &progress, &[])?)
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let (tensors, meta, progress) = st::read_training(bytes, FORMAT, "")?;
        let architecture: Architecture = serde_json::from_str(st::meta(&meta, "architecture")?)
            .map_err(|e| bad(format!("architecture: {e}")))?;
        Ok(Self {
            architecture,
            iteration: progress.iteration,
            seed: progress.seed,
            generator_steps: progress.generator_steps,
            discriminator_steps: progress.discriminator_steps,
            tensors,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_exact_and_bytes_are_stable() {
        let mut tensors = BTreeMap::new();
        tensors.insert("b".to_string(), (vec![2, 2], vec![1.0, -2.5, 3.25, f32::MIN_POSITIVE]));
        tensors.insert("a".to_string(), (vec![3], vec![0.1, 0.2, 0.3]));
        let c = Checkpoint {
            architecture: Architecture::paper(),
            iteration: 7,
            seed: 3,
            generator_steps: 7,
            discriminator_steps: 5,
            tensors,
        };
        let bytes = c.to_bytes().unwrap();
        assert_eq!(Checkpoint::from_bytes(&bytes).unwrap(), c);
        for _ in 0..4 {
            assert_eq!(c.to_bytes().unwrap(), bytes);
        }
        assert!(Checkpoint::from_bytes(b"garbage!").is_err());
    }
}
