//! The multi-frame CDNA and DNA GANs (placeholder until the model lands).

use candle_core::{bail, Device, Result};

use super::Architecture;

pub struct Multi;

impl Multi {
    pub fn new(_arch: &Architecture, _seed: u64, _device: &Device) -> Result<Self> {
        bail!("the multi-frame GANs are not built yet")
    }
}
