//! The video GANs of `specs/video.md` on candle: the single-frame DNA GAN with its state head
//! ([`single`]), the multi-frame CDNA and DNA GANs ([`multi`]), the pixel-motion transforms
//! they end in ([`transform`]), the clips they train on ([`data`]), and their training and
//! prediction ([`trainer`]).
//!
//! Every model is a [`VideoGan`]: a generator that predicts the frames after a clip's context
//! and a discriminator that scores a clip, both over the same [`Clip`]. The trainer knows
//! nothing else of them, so the three models share the losses, weight clipping, Adam,
//! checkpoints and resuming.
//!
//! # Conventions
//! - Frames are (N, T, 3, H, W) f32 in [−1, 1] (`u8 / 127.5 − 1`), the context first, then the
//!   frames to predict.
//! - `state_actions` (N, T, 10): for frame j of the clip, the arm's state at that frame (5)
//!   and the action that leads from it to frame j + 1 of the clip (5: the commanded pose,
//!   in the state's space). The last frame's action is that of the raw frame after it where
//!   there is one (zeros otherwise); no model reads it.
//! - Variables are named `generator.<layer>.weight` / `.bias` and `discriminator.…`; batch
//!   norms `<net>.bn<…>` with `weight` (γ), `bias` (β), `running_mean` and `running_var`.
//!   Weight clipping touches every discriminator variable except its batch norms.

pub mod data;
pub mod multi;
pub mod single;
pub mod trainer;
pub mod transform;

use candle_core::{Result, Tensor, Var};
use serde::{Deserialize, Serialize};

pub use train::Mode;

/// Numbers in a state (x, y, z, pitch, yaw) and in an action.
pub const STATE: usize = 5;

/// The model families of `train_video_gan`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// One frame in, the next out, with a state head (the seed's figures 1 and 2).
    SingleDna,
    /// Two context frames, four predicted by 10 CDNA kernels and masks (the seed's figure 3).
    MultiCdna,
    /// Two context frames, four predicted by per-pixel DNA (Vondrick-style dilated convolutions).
    MultiDna,
}

impl ModelKind {
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::SingleDna => "single_dna",
            ModelKind::MultiCdna => "multi_cdna",
            ModelKind::MultiDna => "multi_dna",
        }
    }

    /// Observed frames before the first prediction.
    pub fn context(self) -> usize {
        match self {
            ModelKind::SingleDna => 1,
            ModelKind::MultiCdna | ModelKind::MultiDna => 2,
        }
    }

    /// Frames predicted from one context.
    pub fn predicted(self) -> usize {
        match self {
            ModelKind::SingleDna => 1,
            ModelKind::MultiCdna | ModelKind::MultiDna => 4,
        }
    }
}

/// Everything that fixes a model's tensors: what a checkpoint records and a resumed run must
/// match.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Architecture {
    pub model: ModelKind,
    /// Frame side in pixels (64: the spec's layer sizes assume it).
    pub resolution: usize,
    /// Channel multiplier: a layer the spec gives c channels has `max(1, round(c·width))`.
    pub width: f64,
    /// Taps per side of the DNA transform (single-frame: 5; multi-frame DNA: 10).
    pub dna_k: usize,
    /// CDNA kernels (10) and their side (10).
    pub cdna_kernels: usize,
    pub cdna_k: usize,
}

impl Architecture {
    /// The spec's model of `kind` at full width.
    pub fn spec(model: ModelKind) -> Self {
        let dna_k = if model == ModelKind::SingleDna { 5 } else { 10 };
        Self { model, resolution: 64, width: 1.0, dna_k, cdna_kernels: 10, cdna_k: 10 }
    }

    /// The channels of a layer the spec gives `c` channels.
    pub fn channels(&self, c: usize) -> usize {
        ((c as f64 * self.width).round() as usize).max(1)
    }

    /// Why the architecture cannot be built, if it cannot.
    pub fn check(&self) -> std::result::Result<(), String> {
        if self.resolution != 64 {
            return Err(format!(
                "resolution {} is not supported: the models' layer sizes are the spec's, for 64×64 frames",
                self.resolution
            ));
        }
        if !(self.width.is_finite() && self.width > 0.0 && self.width <= 8.0) {
            return Err(format!("width {} must lie in (0, 8]", self.width));
        }
        if self.dna_k == 0
            || self.dna_k > 16
            || self.cdna_kernels == 0
            || self.cdna_k == 0
            || self.cdna_k > 32
        {
            return Err("dna_k must lie in 1..=16, cdna_kernels ≥ 1 and cdna_k in 1..=32".into());
        }
        Ok(())
    }
}

/// A minibatch of clips (see the module documentation for the layout).
#[derive(Clone, Debug)]
pub struct Clip {
    /// (N, T, 3, H, W) in [−1, 1], T = context + predicted.
    pub frames: Tensor,
    /// (N, T, 10).
    pub state_actions: Tensor,
}

/// What a generator predicts for the frames after the context.
#[derive(Clone, Debug)]
pub struct Predicted {
    /// (N, P, 3, H, W) in [−1, 1] (the transforms of input frames keep that range).
    pub frames: Tensor,
    /// (N, P, 5): the state at each predicted frame, for models with a state head.
    pub states: Option<Tensor>,
}

/// A video GAN as the trainer sees it.
pub trait VideoGan {
    fn architecture(&self) -> &Architecture;
    /// The generator: predicts `clip`'s frames after its context from the context frames and
    /// the state-actions (the single-frame model reads those of frame 0; the multi-frame ones
    /// those of frames 1…4, the four steps that lead to the predicted frames). The frames to
    /// predict, when `clip` holds them, are not read.
    fn generate(&mut self, clip: &Clip, mode: Mode) -> Result<Predicted>;
    /// The discriminator's logits (N) for `clip`'s context followed by `future` (N, P, 3, H, W):
    /// the true frames or a prediction. With `frozen` its variables take no gradient (the
    /// generator's step); gradients still flow to `future`.
    fn discriminate(
        &mut self,
        clip: &Clip,
        future: &Tensor,
        mode: Mode,
        frozen: bool,
    ) -> Result<Tensor>;
    /// Learned variables by name, in creation order.
    fn generator_vars(&self) -> &[(String, Var)];
    fn discriminator_vars(&self) -> &[(String, Var)];
    /// Batch-norm running statistics by name (both networks).
    fn buffers(&self) -> Vec<(String, Tensor)>;
    /// Replaces the running statistic `name`; false if there is none of that name.
    fn set_buffer(&mut self, name: &str, t: Tensor) -> bool;
}

/// The model of `arch`, initialized from `seed`.
pub fn build(
    arch: &Architecture,
    seed: u64,
    device: &candle_core::Device,
) -> Result<Box<dyn VideoGan + Send>> {
    arch.check().map_err(candle_core::Error::Msg)?;
    Ok(match arch.model {
        ModelKind::SingleDna => Box::new(single::SingleDna::new(arch, seed, device)?),
        ModelKind::MultiCdna | ModelKind::MultiDna => {
            Box::new(multi::Multi::new(arch, seed, device)?)
        }
    })
}

/// The (N, C) values `v` tiled to (N, C, h, w).
pub fn tile2d(v: &Tensor, h: usize, w: usize) -> Result<Tensor> {
    let (n, c) = v.dims2()?;
    v.reshape((n, c, 1, 1))?.broadcast_as((n, c, h, w))?.contiguous()
}
