//! The discriminator both multi-frame GANs share (layers and shapes in [`super`]).

use candle_core::{bail, Device, Result, Tensor};
use conv3d::Conv3dConfig;
use train::batchnorm::{bn_forward, Activation, BatchNormInit};
use train::Init;

use super::{conv_config, Conv, Net, CONTEXT, PREDICTED, SA};
use crate::model::{Architecture, Clip, Mode, STATE};

pub(super) struct Discriminator {
    pub(super) net: Net,
    /// `conv1` (bias), `conv2`…`conv4` (batch norms 0…2), `conv5` (bias).
    convs: Vec<Conv>,
}

impl Discriminator {
    pub(super) fn new(arch: &Architecture, seed: u64, device: &Device) -> Result<Self> {
        let mut init = Init::new(seed, device);
        let c = |x| arch.channels(x);
        let mut bns = Vec::new();
        let mut convs = vec![Conv::new(
            &mut init,
            "discriminator.conv1",
            [3 + SA, c(32)],
            [1, 3, 3],
            conv_config([1, 2, 2]),
            true,
        )?];
        let down = Conv3dConfig { stride: [2; 3], padding: [1; 3], dilation: [1; 3] };
        for (i, (cin, cout)) in
            [(c(32), c(64)), (c(64), c(128)), (c(128), c(256))].into_iter().enumerate()
        {
            let name = format!("discriminator.conv{}", i + 2);
            convs.push(Conv::new(&mut init, &name, [cin, cout], [3, 3, 3], down, false)?);
            bns.push(init.batch_norm(&format!("discriminator.bn{}", i + 2), cout)?);
        }
        convs.push(Conv::new(
            &mut init,
            "discriminator.conv5",
            [c(256), 1],
            [1, 4, 4],
            Conv3dConfig::default(),
            true,
        )?);
        Ok(Self { net: Net { vars: init.vars, bns }, convs })
    }

    /// The logits (N) of `clip`'s context followed by `future` (N, 4, 3, H, W).
    pub(super) fn forward(
        &mut self,
        clip: &Clip,
        future: &Tensor,
        resolution: usize,
        mode: Mode,
        frozen: bool,
    ) -> Result<Tensor> {
        let x = input(clip, future, resolution)?;
        let last = self.convs.len() - 1;
        let mut h = x;
        for (i, conv) in self.convs.iter().enumerate() {
            h = if i == 0 {
                conv.forward_act(&h, frozen, Activation::LeakyRelu)?
            } else if i < last {
                let h = conv.forward(&h, frozen)?;
                bn_forward(&mut self.net.bns[i - 1].1, &h, Activation::LeakyRelu, mode, frozen)?
            } else {
                conv.forward(&h, frozen)?
            };
        }
        h.flatten_all()
    }
}

/// The discriminator's input (N, 3 + 10, 6, H, W): the context frames then `future`, and on the
/// channels each frame's state-action tiled over the frame, the last frame's action zeroed.
fn input(clip: &Clip, future: &Tensor, resolution: usize) -> Result<Tensor> {
    let (n, t, c, h, w) = clip.frames.dims5()?;
    let frames = CONTEXT + PREDICTED;
    let want = (n, PREDICTED, 3, resolution, resolution);
    if t < CONTEXT || c != 3 || h != resolution || w != resolution || future.dims5()? != want {
        bail!(
            "multi-frame discriminator: frames {:?} and future {:?}, want (N, ≥ {CONTEXT}, 3, {resolution}, {resolution}) and {want:?}",
            clip.frames.dims(),
            future.dims()
        );
    }
    let (sn, st, sc) = clip.state_actions.dims3()?;
    if sn != n || st < frames || sc != SA {
        bail!(
            "multi-frame discriminator: state-actions of shape {:?}, want ({n}, ≥ {frames}, {SA})",
            clip.state_actions.dims()
        );
    }
    let mut keep = vec![1f32; frames * SA];
    keep[(frames - 1) * SA + STATE..].fill(0.0);
    let keep = Tensor::from_vec(keep, (1, frames, SA), clip.state_actions.device())?
        .to_dtype(clip.state_actions.dtype())?;
    let sa = clip.state_actions.narrow(1, 0, frames)?.broadcast_mul(&keep)?;
    super::clip_input::input(&clip.frames.narrow(1, 0, CONTEXT)?, future, &sa)
}
