//! The multi-frame GANs of `specs/video.md`: two context frames in, four predicted frames out,
//! through 3-D convolutions with small temporal kernels. The generator is either the CDNA one
//! (the seed's figure 3: 10 whole-frame kernels per step composited by masks, [`cdna`]) or the
//! DNA one (Vondrick-style dilated convolutions and per-pixel 10×10 taps, [`dna`]), chosen by
//! [`Architecture::model`]; both share the discriminator ([`discriminator`]).
//!
//! Everything runs in NCDHW: clip frames (N, T, 3, H, W) become (N, 3, T, H, W) by a transpose.
//! Shapes below are (C, T, H, W) at width 1, c(x) = [`Architecture::channels`]`(x)`; "/2" is a
//! stride of 2 on that axis; convolutions pad 1 on H and W (0 on T) unless said otherwise. The
//! 40 state-actions are those of clip frames 1…4 (the four steps that lead to the predicted
//! frames 2…5), flattened; frame₂ is the last context frame (clip frame 1).
//!
//! # CDNA generator
//! | layer | kernel (t×h×w), stride | output | then |
//! |---|---|---|---|
//! | input: context frames | | 3 × 2 × 64 × 64 | |
//! | `conv1` | 1×3×3, 1×2×2 | c(32) × 2 × 32 × 32 | BN + ReLU (`bn1`) |
//! | `conv2` | 1×3×3 | c(64) × 2 × 32 × 32 | BN + ReLU (`bn2`) |
//! | `conv3` | 1×3×3, 1×2×2 | c(128) × 2 × 16 × 16 | BN + ReLU (`bn3`) |
//! | `conv4` | 1×3×3 | c(256) × 2 × 16 × 16 | BN + ReLU (`bn4`) |
//! | `conv5` | 2×3×3, 2×2×2 | c(256) × 1 × 8 × 8 | BN + ReLU (`bn5`): the bottleneck |
//! | `dense` (bias) | flattened bottleneck ‖ 40 state-actions | K·4·k·k | kernels (N, K, 4, k, k), [`normalize_kernels`] per step |
//! | bottleneck ‖ state-actions tiled over 1×8×8 | | (c(256) + 40) × 1 × 8 × 8 | |
//! | `deconv1` (transposed) | 4×1×1 | c(256) × 4 × 8 × 8 | BN + ReLU (`bn_deconv1`) |
//! | `deconv2` (transposed) | 1×4×4, 1×2×2, pad (0, 1, 1) | c(128) × 4 × 16 × 16 | BN + ReLU (`bn_deconv2`) |
//! | `deconv3` (transposed) | 1×4×4, 1×2×2, pad (0, 1, 1) | c(64) × 4 × 32 × 32 | BN + ReLU (`bn_deconv3`) |
//! | ‖ skip: `conv1`'s output, its 2 time steps stacked on channels, repeated over the 4 steps | | (c(64) + 2·c(32)) × 4 × 32 × 32 | |
//! | `deconv4` (transposed) | 1×4×4, 1×2×2, pad (0, 1, 1) | c(32) × 4 × 64 × 64 | BN + ReLU (`bn_deconv4`) |
//! | `masks` (bias) | 1×1×1 | (K + 1) × 4 × 64 × 64 | softmax over the K + 1 channels |
//!
//! K = `cdna_kernels` (10) and k = `cdna_k` (10). Step t (0…3) predicts
//! `mask₀·frame₂ + Σᵢ maskᵢ·(kernelᵢ,ₜ ⊛ frame₂)` ([`transform::cdna`]), mask channel 0 the copy
//! of frame₂; a convex combination of frame₂'s pixels, so it stays in [−1, 1].
//!
//! # DNA generator
//! | layer | kernel (t×h×w), dilation | output | then |
//! |---|---|---|---|
//! | input: context frames | | 3 × 2 × 64 × 64 | |
//! | `conv1` | 1×3×3, dilation 1, pad (0, 1, 1) | c(32) × 2 × 64 × 64 | BN + ReLU (`bn1`) |
//! | `conv2` | 1×3×3, dilation 2, pad (0, 2, 2) | c(32) × 2 × 64 × 64 | BN + ReLU (`bn2`) |
//! | `conv3` | 1×3×3, dilation 4, pad (0, 4, 4) | c(64) × 2 × 64 × 64 | BN + ReLU (`bn3`) |
//! | `conv4` | 1×3×3, dilation 6, pad (0, 6, 6) | c(64) × 2 × 64 × 64 | BN + ReLU (`bn4`) |
//! | `conv5` | 2×1×1, valid | c(64) × 1 × 64 × 64 | BN + ReLU (`bn5`) |
//! | ‖ state-actions tiled over 1×64×64 | | (c(64) + 40) × 1 × 64 × 64 | |
//! | `deconv1` (transposed) | 2×1×1, 2×1×1 | c(64) × 2 × 64 × 64 | BN + ReLU (`bn_deconv1`) |
//! | `deconv2` (transposed, bias) | 2×1×1, 2×1×1 | k² × 4 × 64 × 64 | linear; softmax over the k² taps |
//!
//! k = `dna_k` (10). Step t applies its per-pixel weights to frame₂ ([`transform::dna`]):
//! each pixel an expectation of frame₂'s pixels, so in [−1, 1].
//!
//! # Discriminator (both)
//! | layer | kernel (t×h×w), stride | output | then |
//! |---|---|---|---|
//! | input: 6 frames (context, then the future) ‖ per-frame state-actions tiled over 64×64 | | (3 + 10) × 6 × 64 × 64 | |
//! | `conv1` (bias) | 1×3×3, 1×2×2 | c(32) × 6 × 32 × 32 | LeakyReLU 0.2 (no BN, DCGAN's convention) |
//! | `conv2` | 3×3×3, 2×2×2, pad 1 | c(64) × 3 × 16 × 16 | BN + LeakyReLU (`bn2`) |
//! | `conv3` | 3×3×3, 2×2×2, pad 1 | c(128) × 2 × 8 × 8 | BN + LeakyReLU (`bn3`) |
//! | `conv4` | 3×3×3, 2×2×2, pad 1 | c(256) × 1 × 4 × 4 | BN + LeakyReLU (`bn4`) |
//! | `conv5` (bias) | 1×4×4, valid | 1 × 1 × 1 × 1 | the logit |
//!
//! The last frame's action (that of the step after the clip) is zeroed: no model reads it (see
//! [`super`]); its state stays.
//!
//! Variables are `generator.<layer>.weight` / `.bias`, `discriminator.<layer>.…`, batch norms
//! `<net>.bn…` (see the tables). Convolution and dense weights are N(0, 0.02), biases 0, batch
//! norms γ ~ N(1, 0.02) and β = 0 ([`BatchNormInit`]); initial values depend on the seed and
//! the name only. Convolutions followed by a batch norm have no bias (β takes its place).
//!
//! [`normalize_kernels`]: super::transform::normalize_kernels
//! [`transform::cdna`]: super::transform::cdna
//! [`transform::dna`]: super::transform::dna

mod cdna;
mod clip_input;
mod discriminator;
mod dna;
#[cfg(test)]
mod tests;

use candle_core::{bail, Device, Result, Tensor, Var};
use conv3d::{Conv3dConfig, ConvTranspose3dConfig};
use train::batchnorm::Activation;
use train::bias_act::bias_act;
use train::Init;

use super::{Architecture, Clip, Mode, ModelKind, Predicted, VideoGan};
use cdna::CdnaGenerator;
use discriminator::Discriminator;
use dna::DnaGenerator;

/// Context frames the multi-frame models observe.
pub const CONTEXT: usize = 2;
/// Frames they predict.
pub const PREDICTED: usize = 4;
/// Numbers in one frame's state-action.
const SA: usize = 2 * super::STATE;

/// A multi-frame GAN: the CDNA or DNA generator and the discriminator.
pub struct Multi {
    arch: Architecture,
    generator: Generator,
    discriminator: Discriminator,
}

enum Generator {
    Cdna(CdnaGenerator),
    Dna(DnaGenerator),
}

impl Multi {
    pub fn new(arch: &Architecture, seed: u64, device: &Device) -> Result<Self> {
        if let Err(e) = arch.check() {
            bail!("{e}");
        }
        let generator = match arch.model {
            ModelKind::MultiCdna => Generator::Cdna(CdnaGenerator::new(arch, seed, device)?),
            ModelKind::MultiDna => Generator::Dna(DnaGenerator::new(arch, seed, device)?),
            ModelKind::SingleDna => {
                bail!("the multi-frame GAN cannot build model {}", arch.model.name())
            }
        };
        let discriminator = Discriminator::new(arch, seed, device)?;
        Ok(Self { arch: arch.clone(), generator, discriminator })
    }
}

impl VideoGan for Multi {
    fn architecture(&self) -> &Architecture {
        &self.arch
    }

    fn generate(&mut self, clip: &Clip, mode: Mode) -> Result<Predicted> {
        let inputs = GeneratorInputs::new(clip, self.arch.resolution)?;
        let frames = match &mut self.generator {
            Generator::Cdna(g) => g.forward(&inputs, mode)?,
            Generator::Dna(g) => g.forward(&inputs, mode)?,
        };
        Ok(Predicted { frames, states: None })
    }

    fn discriminate(
        &mut self,
        clip: &Clip,
        future: &Tensor,
        mode: Mode,
        frozen: bool,
    ) -> Result<Tensor> {
        self.discriminator.forward(clip, future, self.arch.resolution, mode, frozen)
    }

    fn generator_vars(&self) -> &[(String, Var)] {
        match &self.generator {
            Generator::Cdna(g) => &g.net.vars,
            Generator::Dna(g) => &g.net.vars,
        }
    }

    fn discriminator_vars(&self) -> &[(String, Var)] {
        &self.discriminator.net.vars
    }

    fn buffers(&self) -> Vec<(String, Tensor)> {
        let g = match &self.generator {
            Generator::Cdna(g) => &g.net,
            Generator::Dna(g) => &g.net,
        };
        let mut out = train::batchnorm::buffers(&g.bns);
        out.extend(train::batchnorm::buffers(&self.discriminator.net.bns));
        out
    }

    fn set_buffer(&mut self, name: &str, t: Tensor) -> bool {
        let g = match &mut self.generator {
            Generator::Cdna(g) => &mut g.net,
            Generator::Dna(g) => &mut g.net,
        };
        if name.starts_with("generator.") {
            train::batchnorm::set_buffer(&mut g.bns, name, t)
        } else {
            train::batchnorm::set_buffer(&mut self.discriminator.net.bns, name, t)
        }
    }
}

/// What both generators read of a clip.
struct GeneratorInputs {
    /// The context frames in NCDHW: (N, 3, 2, H, W).
    context: Tensor,
    /// frame₂, the last context frame: (N, 3, H, W).
    last: Tensor,
    /// The state-actions of clip frames 1…4, flattened: (N, 40).
    state_actions: Tensor,
}

impl GeneratorInputs {
    fn new(clip: &Clip, resolution: usize) -> Result<Self> {
        let (n, t, c, h, w) = clip.frames.dims5()?;
        if t < CONTEXT || c != 3 || h != resolution || w != resolution {
            bail!(
                "multi-frame generator: frames of shape {:?}, want (N, ≥ {CONTEXT}, 3, {resolution}, {resolution})",
                clip.frames.dims()
            );
        }
        let (sn, st, sc) = clip.state_actions.dims3()?;
        if sn != n || st < 1 + PREDICTED || sc != SA {
            bail!(
                "multi-frame generator: state-actions of shape {:?}, want ({n}, ≥ {}, {SA})",
                clip.state_actions.dims(),
                1 + PREDICTED
            );
        }
        let frames = clip.frames.narrow(1, 0, CONTEXT)?;
        Ok(Self {
            context: frames.transpose(1, 2)?.contiguous()?,
            last: frames.narrow(1, CONTEXT - 1, 1)?.squeeze(1)?.contiguous()?,
            state_actions: clip
                .state_actions
                .narrow(1, 1, PREDICTED)?
                .reshape((n, PREDICTED * SA))?,
        })
    }
}

/// A network's variables in creation order and its batch norms.
struct Net {
    vars: Vec<(String, Var)>,
    bns: Vec<(String, train::batchnorm::BatchNorm)>,
}

/// `v` itself, or detached from the graph when `frozen`.
fn pick(v: &Var, frozen: bool) -> Tensor {
    if frozen {
        v.as_detached_tensor()
    } else {
        v.as_tensor().clone()
    }
}

/// The (N, C) values `v` tiled to (N, C, t, h, w).
fn tile3d(v: &Tensor, t: usize, h: usize, w: usize) -> Result<Tensor> {
    let (n, c) = v.dims2()?;
    v.reshape((n, c, 1, 1, 1))?.broadcast_as((n, c, t, h, w))?.contiguous()
}

/// A 3-D convolution with an optional bias.
struct Conv {
    weight: Var,
    bias: Option<Var>,
    config: Conv3dConfig,
}

impl Conv {
    /// `<name>.weight` (cout, cin, kernel…) ~ N(0, 0.02) and, with `bias`, `<name>.bias` = 0.
    fn new(
        init: &mut Init,
        name: &str,
        [cin, cout]: [usize; 2],
        kernel: [usize; 3],
        config: Conv3dConfig,
        bias: bool,
    ) -> Result<Self> {
        let [kd, kh, kw] = kernel;
        let weight = init.normal(&format!("{name}.weight"), &[cout, cin, kd, kh, kw], 0.0, 0.02)?;
        let bias =
            if bias { Some(init.constant(&format!("{name}.bias"), &[cout], 0.0)?) } else { None };
        Ok(Self { weight, bias, config })
    }

    fn forward(&self, x: &Tensor, frozen: bool) -> Result<Tensor> {
        self.forward_act(x, frozen, Activation::Identity)
    }

    /// The convolution, its bias (fused with `act`, [`bias_act`]) and `act`.
    fn forward_act(&self, x: &Tensor, frozen: bool, act: Activation) -> Result<Tensor> {
        let y = conv3d::conv3d_with(x, &pick(&self.weight, frozen), &self.config)?;
        match &self.bias {
            Some(b) => bias_act(&y, &pick(b, frozen), act),
            None => act.apply_tensor(&y),
        }
    }
}

/// A 3-D transposed convolution with an optional bias.
struct Deconv {
    weight: Var,
    bias: Option<Var>,
    config: ConvTranspose3dConfig,
}

impl Deconv {
    /// `<name>.weight` (cin, cout, kernel…) ~ N(0, 0.02) and, with `bias`, `<name>.bias` = 0.
    fn new(
        init: &mut Init,
        name: &str,
        [cin, cout]: [usize; 2],
        kernel: [usize; 3],
        config: ConvTranspose3dConfig,
        bias: bool,
    ) -> Result<Self> {
        let [kd, kh, kw] = kernel;
        let weight = init.normal(&format!("{name}.weight"), &[cin, cout, kd, kh, kw], 0.0, 0.02)?;
        let bias =
            if bias { Some(init.constant(&format!("{name}.bias"), &[cout], 0.0)?) } else { None };
        Ok(Self { weight, bias, config })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.conv(x)?;
        match &self.bias {
            Some(b) => bias_act(&y, b.as_tensor(), Activation::Identity),
            None => Ok(y),
        }
    }

    /// The transposed convolution alone, without its bias.
    fn conv(&self, x: &Tensor) -> Result<Tensor> {
        conv3d::conv_transpose3d_with(x, self.weight.as_tensor(), &self.config)
    }
}

/// A convolution of (kd, kh, kw) with stride (sd, sh, sw), padding (0, 1, 1).
fn conv_config(stride: [usize; 3]) -> Conv3dConfig {
    Conv3dConfig { stride, padding: [0, 1, 1], dilation: [1; 3] }
}

/// The dense layer `x · weightᵀ + bias`. In evaluation mode one row at a time: the GEMM's
/// blocking depends on the row count, and a clip's prediction must not depend on the batch it
/// is in.
fn dense(x: &Tensor, weight: &Var, bias: &Var, mode: Mode) -> Result<Tensor> {
    let wt = weight.as_tensor().t()?;
    let n = x.dim(0)?;
    let y = if mode == Mode::Eval && n > 1 {
        let rows =
            (0..n).map(|i| conv3d::matmul(&x.narrow(0, i, 1)?, &wt)).collect::<Result<Vec<_>>>()?;
        Tensor::cat(&rows, 0)?
    } else {
        conv3d::matmul(x, &wt)?
    };
    y.broadcast_add(bias.as_tensor())
}
