//! The multi-frame CDNA and DNA GANs (placeholder until the model lands).

use candle_core::{bail, Device, Result, Tensor, Var};

use super::{Architecture, Clip, Mode, Predicted, VideoGan};

pub struct Multi;

impl Multi {
    pub fn new(_arch: &Architecture, _seed: u64, _device: &Device) -> Result<Self> {
        bail!("the multi-frame GANs are not built yet")
    }
}

impl VideoGan for Multi {
    fn architecture(&self) -> &Architecture {
        unreachable!("placeholder")
    }
    fn generate(&mut self, _: &Clip, _: Mode) -> Result<Predicted> {
        bail!("placeholder")
    }
    fn discriminate(&mut self, _: &Clip, _: &Tensor, _: Mode, _: bool) -> Result<Tensor> {
        bail!("placeholder")
    }
    fn generator_vars(&self) -> &[(String, Var)] {
        &[]
    }
    fn discriminator_vars(&self) -> &[(String, Var)] {
        &[]
    }
    fn buffers(&self) -> Vec<(String, Tensor)> {
        Vec::new()
    }
    fn set_buffer(&mut self, _: &str, _: Tensor) -> bool {
        false
    }
}
