//! The single-frame DNA GAN (placeholder until the model lands).

use candle_core::{bail, Device, Result};

use super::Architecture;

pub struct SingleDna;

impl SingleDna {
    pub fn new(_arch: &Architecture, _seed: u64, _device: &Device) -> Result<Self> {
        bail!("the single-frame DNA GAN is not built yet")
    }
}
