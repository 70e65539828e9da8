//! The single-frame DNA GAN of `specs/video.md` (the seed's figures 1 and 2): a generator that
//! predicts the next frame and the arm's next state from one frame and its state-action, and a
//! discriminator that scores a pair of consecutive frames given that state-action.
//!
//! Channel counts are the spec's scaled by [`Architecture::channels`] (the table gives them at
//! width 1); the 10 state-action channels, the 5 state numbers and the k² DNA taps are not
//! scaled. Convolutions are the `conv3d` crate's 2-D kernels; "5×5/2" layers use padding 2
//! (transposed ones output padding 1), "3×3/2" padding 1, so that every stride-2 layer halves or
//! doubles the side exactly.
//!
//! Generator (`generator.…`, ReLU after every batch norm):
//!
//! | layer     | op                                   | output        | after                     |
//! |-----------|--------------------------------------|---------------|---------------------------|
//! | input     | frame 0                              | 3 × 64 × 64   |                           |
//! | `conv1`   | conv 5×5/2                           | 32 × 32 × 32  | `bn1`, ReLU               |
//! | `conv2`   | conv 5×5/2                           | 64 × 16 × 16  | `bn2`, ReLU               |
//! | `conv3`   | conv 5×5/2                           | 128 × 8 × 8   | `bn3`, ReLU               |
//! | `conv4`   | conv 5×5/2                           | 256 × 4 × 4   | `bn4`, ReLU               |
//! | concat    | state-action 0 tiled                 | 266 × 4 × 4   |                           |
//! | `deconv1` | transposed conv 5×5/2                | 128 × 8 × 8   | `bn_deconv1`, ReLU        |
//! | `deconv2` | transposed conv 5×5/2                | 128 × 16 × 16 | `bn_deconv2`, ReLU: branch |
//! | `state1`  | conv 3×3/2 of the branch             | 64 × 8 × 8    | `bn_state1`, ReLU         |
//! | `state2`  | conv 3×3/2                           | 32 × 4 × 4    | `bn_state2`, ReLU         |
//! | `state3`  | conv 4×4 valid, bias                 | 5             | linear: the next state    |
//! | `deconv3` | transposed conv 5×5/2 of the branch  | 128 × 32 × 32 | `bn_deconv3`, ReLU        |
//! | `deconv4` | transposed conv 5×5/2, bias          | k² × 64 × 64  | linear                    |
//! | DNA       | softmax over the k² taps, [`transform::dna`] of frame 0 ([`transform::dna_softmax`], fused with `deconv4`'s bias) | 3 × 64 × 64 | the next frame |
//!
//! Discriminator (`discriminator.…`, LeakyReLU(0.2) after every hidden layer):
//!
//! | layer   | op                     | output        | after            |
//! |---------|------------------------|---------------|------------------|
//! | input   | frame 0 ‖ future frame | 6 × 64 × 64   |                  |
//! | `conv1` | conv 5×5/2, bias       | 64 × 32 × 32  | LeakyReLU        |
//! | `conv2` | conv 5×5/2             | 128 × 16 × 16 | `bn2`, LeakyReLU |
//! | concat  | state-action 0 tiled   | 138 × 16 × 16 |                  |
//! | `conv3` | conv 5×5/2             | 128 × 8 × 8   | `bn3`, LeakyReLU |
//! | `conv4` | conv 5×5/2             | 256 × 4 × 4   | `bn4`, LeakyReLU |
//! | `conv5` | conv 5×5/2             | 512 × 2 × 2   | `bn5`, LeakyReLU |
//! | `out`   | conv 2×2 valid, bias   | 1: the logit  | linear           |
//!
//! The spec puts batch norm on every hidden layer; the discriminator's first layer has none
//! (a bias instead): the DCGAN convention (Radford et al. 2016, who found batch norm on the
//! discriminator's input layer to make training oscillate and diverge). Layers followed by a
//! batch norm have no bias (β takes its place). In evaluation mode batch norms use their
//! running statistics, so a clip's prediction does not depend on the others in its batch.
//!
//! Initialization (seeded by variable name, [`train::Init`]): convolution weights N(0, 0.02),
//! biases 0, batch norms γ ~ N(1, 0.02), β = 0.

use candle_core::{bail, Device, Result, Tensor, Var};
use conv3d::{conv2d, conv_transpose2d, Conv2dConfig, ConvTranspose2dConfig};
use train::batchnorm::{bn_forward, buffers, set_buffer, Activation, BatchNorm, BatchNormInit};
use train::bias_act::bias_act;
use train::Init;

use super::{tile2d, transform, Architecture, Clip, Mode, ModelKind, Predicted, VideoGan, STATE};

/// Numbers in a state-action (the state and the action).
const STATE_ACTION: usize = 2 * STATE;

/// A convolution or transposed convolution.
#[derive(Clone, Copy, Debug)]
enum Op {
    Conv(Conv2dConfig),
    Deconv(ConvTranspose2dConfig),
}

/// 5×5 stride-2 "same" convolution: halves the side.
const DOWN5: Op = Op::Conv(Conv2dConfig { stride: [2; 2], padding: [2; 2], dilation: [1; 2] });
/// 3×3 stride-2 "same" convolution: halves the side.
const DOWN3: Op = Op::Conv(Conv2dConfig { stride: [2; 2], padding: [1; 2], dilation: [1; 2] });
/// Valid convolution with stride 1 (the heads: the kernel covers the whole map).
const VALID: Op = Op::Conv(Conv2dConfig { stride: [1; 2], padding: [0; 2], dilation: [1; 2] });
/// 5×5 stride-2 transposed convolution: doubles the side.
const UP5: Op = Op::Deconv(ConvTranspose2dConfig {
    stride: [2; 2],
    padding: [2; 2],
    output_padding: [1; 2],
    dilation: [1; 2],
});

/// One layer: its weight, its bias (layers without a batch norm) or the batch norm that follows
/// it (index into the network's list), and what it does after the convolution.
struct Layer {
    op: Op,
    weight: Var,
    bias: Option<Var>,
    bn: Option<usize>,
    tail: Tail,
}

/// What a layer does after its convolution when it has no batch norm.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Tail {
    /// Bias, then the network's activation (the discriminator's first layer).
    BiasActivation,
    /// Bias only: a linear output.
    Linear,
    /// Batch norm fused with the network's activation, no bias.
    BatchNorm,
}

/// Creates one network's layers with their seeded variables.
struct Builder<'a> {
    init: Init<'a>,
    bns: Vec<(String, BatchNorm)>,
    net: &'static str,
}

impl<'a> Builder<'a> {
    fn new(net: &'static str, seed: u64, device: &'a Device) -> Self {
        Self { init: Init::new(seed, device), bns: Vec::new(), net }
    }

    /// Layer `name` from `cin` to `cout` channels with a k×k kernel; its batch norm, when it
    /// has one, is `bn`.
    fn layer(
        &mut self,
        name: &str,
        op: Op,
        (cin, cout, k): (usize, usize, usize),
        tail: Tail,
        bn: &str,
    ) -> Result<Layer> {
        let shape = match op {
            Op::Conv(_) => [cout, cin, k, k],
            Op::Deconv(_) => [cin, cout, k, k],
        };
        let net = self.net;
        let weight = self.init.normal(&format!("{net}.{name}.weight"), &shape, 0.0, 0.02)?;
        let (bias, bn) = if tail == Tail::BatchNorm {
            self.bns.push(self.init.batch_norm(&format!("{net}.{bn}"), cout)?);
            (None, Some(self.bns.len() - 1))
        } else {
            (Some(self.init.constant(&format!("{net}.{name}.bias"), &[cout], 0.0)?), None)
        };
        Ok(Layer { op, weight, bias, bn, tail })
    }
}

/// How one forward pass runs: the mode, whether the variables are frozen and the activation.
#[derive(Clone, Copy)]
struct Pass {
    mode: Mode,
    frozen: bool,
    act: Activation,
}

impl Layer {
    fn forward(&self, x: &Tensor, bns: &mut [(String, BatchNorm)], p: Pass) -> Result<Tensor> {
        let h = self.conv(x, p)?;
        if let Some(i) = self.bn {
            return normalize(&mut bns[i].1, &h, p);
        }
        let act = match self.tail {
            Tail::BiasActivation => p.act,
            Tail::Linear | Tail::BatchNorm => Activation::Identity,
        };
        match &self.bias {
            Some(b) => bias_act(&h, &pick(b, p), act),
            None => act.apply_tensor(&h),
        }
    }

    /// The convolution alone, without its bias or what follows.
    fn conv(&self, x: &Tensor, p: Pass) -> Result<Tensor> {
        let w = pick(&self.weight, p);
        match &self.op {
            Op::Conv(c) => conv2d(x, &w, c),
            Op::Deconv(c) => conv_transpose2d(x, &w, c),
        }
    }
}

/// `v`, detached when the pass is frozen.
fn pick(v: &Var, p: Pass) -> Tensor {
    if p.frozen {
        v.as_detached_tensor()
    } else {
        v.as_tensor().clone()
    }
}

/// Batch norm fused with `p.act`, in `p.mode`, its γ and β detached when `p.frozen`.
fn normalize(bn: &mut BatchNorm, x: &Tensor, p: Pass) -> Result<Tensor> {
    bn_forward(bn, x, p.act, p.mode, p.frozen)
}

/// Frame 0 (N, 3, H, W) and state-action 0 (N, 10) of a clip.
fn first(clip: &Clip) -> Result<(Tensor, Tensor)> {
    let frame = clip.frames.narrow(1, 0, 1)?.squeeze(1)?.contiguous()?;
    let sa = clip.state_actions.narrow(1, 0, 1)?.squeeze(1)?.contiguous()?;
    if sa.dim(1)? != STATE_ACTION {
        bail!("single_dna: state-actions of {} numbers, want {STATE_ACTION}", sa.dim(1)?);
    }
    Ok((frame, sa))
}

/// The generator: frame 0 and state-action 0 → the next frame and the next state.
struct Generator {
    vars: Vec<(String, Var)>,
    bns: Vec<(String, BatchNorm)>,
    encoder: Vec<Layer>,
    /// `deconv1`, `deconv2`: up to the branch point.
    middle: Vec<Layer>,
    state: Vec<Layer>,
    frame: Vec<Layer>,
    k: usize,
}

impl Generator {
    fn new(arch: &Architecture, seed: u64, device: &Device) -> Result<Self> {
        let c = |n| arch.channels(n);
        let (k, bn) = (arch.dna_k, Tail::BatchNorm);
        let mut b = Builder::new("generator", seed, device);
        let mut encoder = Vec::new();
        let mut cin = 3;
        for (i, n) in [32, 64, 128, 256].into_iter().enumerate() {
            let i = i + 1;
            encoder.push(b.layer(
                &format!("conv{i}"),
                DOWN5,
                (cin, c(n), 5),
                bn,
                &format!("bn{i}"),
            )?);
            cin = c(n);
        }
        let middle = vec![
            b.layer("deconv1", UP5, (c(256) + STATE_ACTION, c(128), 5), bn, "bn_deconv1")?,
            b.layer("deconv2", UP5, (c(128), c(128), 5), bn, "bn_deconv2")?,
        ];
        let state = vec![
            b.layer("state1", DOWN3, (c(128), c(64), 3), bn, "bn_state1")?,
            b.layer("state2", DOWN3, (c(64), c(32), 3), bn, "bn_state2")?,
            b.layer("state3", VALID, (c(32), STATE, 4), Tail::Linear, "")?,
        ];
        let frame = vec![
            b.layer("deconv3", UP5, (c(128), c(128), 5), bn, "bn_deconv3")?,
            b.layer("deconv4", UP5, (c(128), k * k, 5), Tail::Linear, "")?,
        ];
        Ok(Self { vars: b.init.vars, bns: b.bns, encoder, middle, state, frame, k })
    }

    fn forward(&mut self, clip: &Clip, mode: Mode) -> Result<Predicted> {
        let (frame, sa) = first(clip)?;
        let n = frame.dim(0)?;
        let p = Pass { mode, frozen: false, act: Activation::Relu };
        let mut h = frame.clone();
        for l in &self.encoder {
            h = l.forward(&h, &mut self.bns, p)?;
        }
        let (_, _, hh, hw) = h.dims4()?;
        h = Tensor::cat(&[&h, &tile2d(&sa, hh, hw)?], 1)?;
        for l in &self.middle {
            h = l.forward(&h, &mut self.bns, p)?;
        }
        let mut s = h.clone();
        for l in &self.state {
            s = l.forward(&s, &mut self.bns, p)?;
        }
        // The frame head up to `deconv4`'s convolution; its bias, the softmax over the taps and
        // the DNA transform are one fused op.
        let (last, rest) = self.frame.split_last().expect("the frame head has layers");
        let mut m = h;
        for l in rest {
            m = l.forward(&m, &mut self.bns, p)?;
        }
        let m = last.conv(&m, p)?;
        let bias = last.bias.as_ref().expect("deconv4 has a bias");
        let predicted = transform::dna_softmax(&frame, &m, &pick(bias, p), self.k)?;
        Ok(Predicted { frames: predicted.unsqueeze(1)?, states: Some(s.reshape((n, 1, STATE))?) })
    }
}

/// The discriminator: frame 0, the future frame and state-action 0 → a logit.
struct Discriminator {
    vars: Vec<(String, Var)>,
    bns: Vec<(String, BatchNorm)>,
    /// `conv1`, `conv2`: before the state-action joins.
    frames: Vec<Layer>,
    /// `conv3` … `conv5`, then `out`.
    joint: Vec<Layer>,
}

impl Discriminator {
    fn new(arch: &Architecture, seed: u64, device: &Device) -> Result<Self> {
        let c = |n| arch.channels(n);
        let bn = Tail::BatchNorm;
        let mut b = Builder::new("discriminator", seed, device);
        let frames = vec![
            b.layer("conv1", DOWN5, (6, c(64), 5), Tail::BiasActivation, "")?,
            b.layer("conv2", DOWN5, (c(64), c(128), 5), bn, "bn2")?,
        ];
        let joint = vec![
            b.layer("conv3", DOWN5, (c(128) + STATE_ACTION, c(128), 5), bn, "bn3")?,
            b.layer("conv4", DOWN5, (c(128), c(256), 5), bn, "bn4")?,
            b.layer("conv5", DOWN5, (c(256), c(512), 5), bn, "bn5")?,
            b.layer("out", VALID, (c(512), 1, 2), Tail::Linear, "")?,
        ];
        Ok(Self { vars: b.init.vars, bns: b.bns, frames, joint })
    }

    fn forward(
        &mut self,
        clip: &Clip,
        future: &Tensor,
        mode: Mode,
        frozen: bool,
    ) -> Result<Tensor> {
        let (frame, sa) = first(clip)?;
        let next = future.narrow(1, 0, 1)?.squeeze(1)?;
        let p = Pass { mode, frozen, act: Activation::LeakyRelu };
        let mut h = Tensor::cat(&[&frame, &next], 1)?;
        for l in &self.frames {
            h = l.forward(&h, &mut self.bns, p)?;
        }
        let (_, _, hh, hw) = h.dims4()?;
        h = Tensor::cat(&[&h, &tile2d(&sa, hh, hw)?], 1)?;
        for l in &self.joint {
            h = l.forward(&h, &mut self.bns, p)?;
        }
        h.flatten_all()
    }
}

/// The single-frame DNA GAN: one context frame, one predicted frame and the next state.
pub struct SingleDna {
    arch: Architecture,
    generator: Generator,
    discriminator: Discriminator,
}

impl SingleDna {
    pub fn new(arch: &Architecture, seed: u64, device: &Device) -> Result<Self> {
        if arch.model != ModelKind::SingleDna {
            bail!("single_dna: the architecture is that of {}", arch.model.name());
        }
        if let Err(e) = arch.check() {
            bail!("single_dna: {e}");
        }
        Ok(Self {
            arch: arch.clone(),
            generator: Generator::new(arch, seed, device)?,
            discriminator: Discriminator::new(arch, seed, device)?,
        })
    }
}

impl VideoGan for SingleDna {
    fn architecture(&self) -> &Architecture {
        &self.arch
    }

    fn generate(&mut self, clip: &Clip, mode: Mode) -> Result<Predicted> {
        self.generator.forward(clip, mode)
    }

    fn discriminate(
        &mut self,
        clip: &Clip,
        future: &Tensor,
        mode: Mode,
        frozen: bool,
    ) -> Result<Tensor> {
        self.discriminator.forward(clip, future, mode, frozen)
    }

    fn generator_vars(&self) -> &[(String, Var)] {
        &self.generator.vars
    }

    fn discriminator_vars(&self) -> &[(String, Var)] {
        &self.discriminator.vars
    }

    fn buffers(&self) -> Vec<(String, Tensor)> {
        let mut out = buffers(&self.generator.bns);
        out.extend(buffers(&self.discriminator.bns));
        out
    }

    fn set_buffer(&mut self, name: &str, t: Tensor) -> bool {
        set_buffer(&mut self.generator.bns, name, t.clone())
            || set_buffer(&mut self.discriminator.bns, name, t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arch(width: f64) -> Architecture {
        Architecture { width, ..Architecture::spec(ModelKind::SingleDna) }
    }

    fn model(width: f64, seed: u64) -> SingleDna {
        SingleDna::new(&arch(width), seed, &Device::Cpu).unwrap()
    }

    /// Deterministic pseudo-random f32 values in [−1, 1).
    fn values(shape: &[usize], salt: u64) -> Tensor {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n as u64)
            .map(|i| {
                let x = (i + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt.wrapping_mul(0xD1B5);
                let x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
                (((x >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0) as f32
            })
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    /// A clip of `n` two-frame sequences; frame values in [−1, 1] with the first pixels of every
    /// image at exactly −1 and 1.
    fn clip(n: usize, salt: u64) -> Clip {
        let mut f = flat(&values(&[n, 2, 3, 64, 64], salt));
        for img in f.chunks_mut(64 * 64) {
            img[0] = -1.0;
            img[1] = 1.0;
        }
        Clip {
            frames: Tensor::from_vec(f, (n, 2, 3, 64, 64), &Device::Cpu).unwrap(),
            state_actions: values(&[n, 2, 10], salt + 1),
        }
    }

    fn flat(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    }

    fn sub_clip(c: &Clip, i: usize) -> Clip {
        Clip {
            frames: c.frames.narrow(0, i, 1).unwrap(),
            state_actions: c.state_actions.narrow(0, i, 1).unwrap(),
        }
    }

    #[test]
    fn predictions_have_the_shapes_and_stay_within_each_pixels_window() {
        for (width, n) in [(0.125, 2), (0.25, 1)] {
            let mut m = model(width, 1);
            let c = clip(n, 3);
            for mode in [Mode::Train, Mode::Eval] {
                let p = m.generate(&c, mode).unwrap();
                assert_eq!(p.frames.dims(), [n, 1, 3, 64, 64]);
                assert_eq!(p.states.as_ref().unwrap().dims(), [n, 1, STATE]);
                assert!(flat(p.states.as_ref().unwrap()).iter().all(|v| v.is_finite()));
                // DNA of a softmax: every pixel is a convex combination of the k×k window of
                // frame 0 around it (edge-replicated), so it lies between the window's extremes
                // (up to f32 rounding of the weights' sum).
                let (got, input) = (flat(&p.frames), flat(&c.frames));
                let lo = (arch(width).dna_k as isize - 1) / 2;
                let k = arch(width).dna_k as isize;
                for b in 0..n {
                    for ch in 0..3 {
                        for y in 0..64isize {
                            for x in 0..64isize {
                                let (mut min, mut max) = (f32::INFINITY, f32::NEG_INFINITY);
                                for yy in y - lo..y - lo + k {
                                    for xx in x - lo..x - lo + k {
                                        let (yy, xx) = (yy.clamp(0, 63), xx.clamp(0, 63));
                                        let i = ((b * 2 * 3 + ch) * 64 + yy as usize) * 64;
                                        let v = input[i + xx as usize];
                                        (min, max) = (min.min(v), max.max(v));
                                    }
                                }
                                let v = got[((b * 3 + ch) * 64 + y as usize) * 64 + x as usize];
                                assert!(v >= min - 1e-6 && v <= max + 1e-6, "{v} ∉ [{min}, {max}]");
                                assert!((-1.0 - 1e-6..=1.0 + 1e-6).contains(&v));
                            }
                        }
                    }
                }
                let logits = m.discriminate(&c, &p.frames, mode, false).unwrap();
                assert_eq!(logits.dims(), [n]);
                assert!(flat(&logits).iter().all(|v| v.is_finite()));
            }
        }
    }

    /// Learned numbers of a layer list `(cin, cout, k, batch norm)`: the weight, then γ and β
    /// for a batch norm or a bias otherwise.
    fn count(layers: &[(usize, usize, usize, bool)]) -> usize {
        layers.iter().map(|&(i, o, k, bn)| i * o * k * k + if bn { 2 * o } else { o }).sum()
    }

    fn numbers(vars: &[(String, Var)]) -> usize {
        vars.iter().map(|(_, v)| v.as_tensor().elem_count()).sum()
    }

    #[test]
    fn parameter_counts_match_the_layer_lists() {
        for (width, g_total, d_total) in
            [(1.0, Some(2_924_670), Some(4_756_161)), (0.125, None, None), (0.3, None, None)]
        {
            let a = arch(width);
            let c = |n: f64| ((n * width).round() as usize).max(1);
            let t = 25; // k²
            let g = [
                (3, c(32.), 5, true),
                (c(32.), c(64.), 5, true),
                (c(64.), c(128.), 5, true),
                (c(128.), c(256.), 5, true),
                (c(256.) + 10, c(128.), 5, true),
                (c(128.), c(128.), 5, true),
                (c(128.), c(64.), 3, true),
                (c(64.), c(32.), 3, true),
                (c(32.), 5, 4, false),
                (c(128.), c(128.), 5, true),
                (c(128.), t, 5, false),
            ];
            let d = [
                (6, c(64.), 5, false),
                (c(64.), c(128.), 5, true),
                (c(128.) + 10, c(128.), 5, true),
                (c(128.), c(256.), 5, true),
                (c(256.), c(512.), 5, true),
                (c(512.), 1, 2, false),
            ];
            let m = SingleDna::new(&a, 0, &Device::Cpu).unwrap();
            assert_eq!(numbers(m.generator_vars()), count(&g), "generator at width {width}");
            assert_eq!(
                numbers(m.discriminator_vars()),
                count(&d),
                "discriminator at width {width}"
            );
            if let (Some(gt), Some(dt)) = (g_total, d_total) {
                assert_eq!((count(&g), count(&d)), (gt, dt));
            }
            // Names: the networks' prefixes, batch norms (and only they) with `.bn`, each
            // batch norm with its two running statistics.
            let (gv, dv) = (m.generator_vars(), m.discriminator_vars());
            assert!(gv.iter().all(|(n, _)| n.starts_with("generator.")));
            assert!(dv.iter().all(|(n, _)| n.starts_with("discriminator.")));
            let mut names: Vec<&str> = gv.iter().chain(dv).map(|(n, _)| n.as_str()).collect();
            let bn_params = names.iter().filter(|n| n.contains(".bn")).count();
            assert_eq!(bn_params, 2 * (9 + 4));
            assert_eq!(m.buffers().len(), bn_params);
            names.sort_unstable();
            names.dedup();
            assert_eq!(names.len(), gv.len() + dv.len());
            for name in
                ["generator.deconv4.bias", "generator.state3.bias", "discriminator.out.bias"]
            {
                assert!(names.contains(&name), "{name}");
            }
        }
    }

    #[test]
    fn buffers_round_trip_by_name() {
        let mut m = model(0.125, 1);
        let t = Tensor::full(0.5f32, 4, &Device::Cpu).unwrap();
        assert!(m.set_buffer("generator.bn1.running_var", t.clone()));
        let mean = Tensor::full(2f32, 16, &Device::Cpu).unwrap();
        assert!(m.set_buffer("discriminator.bn2.running_mean", mean));
        assert!(!m.set_buffer("discriminator.bn9.running_mean", t.clone()));
        let b: std::collections::HashMap<String, Tensor> = m.buffers().into_iter().collect();
        assert_eq!(flat(&b["generator.bn1.running_var"]), [0.5; 4]);
        assert_eq!(flat(&b["discriminator.bn2.running_mean"]), [2.0; 16]);
        assert_eq!(flat(&b["discriminator.bn2.running_var"]), [1.0; 16]);
        assert_eq!(flat(&b["generator.bn1.running_mean"]), [0.0; 4]);
    }

    /// Predicted frames, states and logits (train mode) and the logits' gradient in `future`.
    fn outputs(seed: u64) -> Vec<Vec<f32>> {
        let mut m = model(0.125, seed);
        let c = clip(2, 7);
        let p = m.generate(&c, Mode::Train).unwrap();
        let future = Var::from_tensor(&p.frames.detach()).unwrap();
        let logits = m.discriminate(&c, future.as_tensor(), Mode::Train, false).unwrap();
        let grads = logits.sum_all().unwrap().backward().unwrap();
        let dw = grads.get(m.discriminator_vars()[0].1.as_tensor()).unwrap();
        vec![
            flat(&p.frames),
            flat(p.states.as_ref().unwrap()),
            flat(&logits),
            flat(grads.get(future.as_tensor()).unwrap()),
            flat(dw),
        ]
    }

    #[test]
    fn outputs_depend_on_the_seed_and_not_on_the_thread_count() {
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        let one = pool(1).install(|| outputs(5));
        let two = pool(2).install(|| outputs(5));
        assert!(one == two, "1 and 2 threads differ");
        assert!(outputs(5) == one, "the same seed differs");
        let other = outputs(6);
        for (a, b) in one.iter().zip(&other) {
            assert_ne!(a, b);
        }
    }

    #[test]
    fn generation_ignores_the_frame_to_predict() {
        let mut m = model(0.125, 2);
        let c = clip(2, 9);
        let mut changed = c.clone();
        let other = clip(2, 10).frames.narrow(1, 1, 1).unwrap();
        changed.frames = Tensor::cat(&[&c.frames.narrow(1, 0, 1).unwrap(), &other], 1).unwrap();
        let a = m.generate(&c, Mode::Eval).unwrap();
        let b = m.generate(&changed, Mode::Eval).unwrap();
        assert_eq!(flat(&a.frames), flat(&b.frames));
        assert_eq!(flat(a.states.as_ref().unwrap()), flat(b.states.as_ref().unwrap()));
    }

    #[test]
    fn evaluation_of_a_clip_does_not_depend_on_its_batch() {
        let mut m = model(0.125, 3);
        let c = clip(3, 11);
        // Running statistics away from their initial 0 and 1.
        for _ in 0..3 {
            m.generate(&c, Mode::Train).unwrap();
            m.discriminate(&c, &c.frames.narrow(1, 1, 1).unwrap(), Mode::Train, false).unwrap();
        }
        let batch = m.generate(&c, Mode::Eval).unwrap();
        let future = c.frames.narrow(1, 1, 1).unwrap();
        let logits = flat(&m.discriminate(&c, &future, Mode::Eval, false).unwrap());
        let close = |a: &[f32], b: &[f32]| {
            assert_eq!(a.len(), b.len());
            let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
            assert!(worst <= 1e-6, "largest difference {worst}");
        };
        for i in 0..3 {
            let one = m.generate(&sub_clip(&c, i), Mode::Eval).unwrap();
            close(&flat(&one.frames), &flat(&batch.frames.narrow(0, i, 1).unwrap()));
            let s = batch.states.as_ref().unwrap().narrow(0, i, 1).unwrap();
            close(&flat(one.states.as_ref().unwrap()), &flat(&s));
            let l = m
                .discriminate(&sub_clip(&c, i), &future.narrow(0, i, 1).unwrap(), Mode::Eval, false)
                .unwrap();
            close(&flat(&l), &logits[i..i + 1]);
        }
    }

    #[test]
    fn a_frozen_discriminator_passes_gradients_to_the_future_only() {
        let mut m = model(0.125, 4);
        let c = clip(2, 13);
        let future = Var::from_tensor(&values(&[2, 1, 3, 64, 64], 14)).unwrap();
        for mode in [Mode::Train, Mode::Eval] {
            let logits = m.discriminate(&c, future.as_tensor(), mode, true).unwrap();
            let grads = logits.sum_all().unwrap().backward().unwrap();
            let g = flat(grads.get(future.as_tensor()).expect("a gradient for the future"));
            assert!(g.iter().any(|&v| v != 0.0));
            for (name, v) in m.discriminator_vars() {
                assert!(grads.get(v.as_tensor()).is_none(), "{name} has a gradient ({mode:?})");
            }
        }
        let logits = m.discriminate(&c, future.as_tensor(), Mode::Train, false).unwrap();
        let grads = logits.sum_all().unwrap().backward().unwrap();
        for (name, v) in m.discriminator_vars() {
            assert!(grads.get(v.as_tensor()).is_some(), "{name} has no gradient");
        }
        assert!(grads.get(future.as_tensor()).is_some());
    }

    /// The probe loss Σ frames·P + Σ states·Q in f64, and the same as a tensor for autograd.
    fn probe_loss(m: &mut SingleDna, c: &Clip) -> (f64, Tensor) {
        let p = m.generate(c, Mode::Train).unwrap();
        let states = p.states.unwrap();
        let (pf, ps) = (values(p.frames.dims(), 21), values(states.dims(), 22));
        let dot = |a: &Tensor, b: &Tensor| {
            flat(a).iter().zip(flat(b)).map(|(&x, y)| x as f64 * y as f64).sum::<f64>()
        };
        let value = dot(&p.frames, &pf) + dot(&states, &ps);
        let t = ((&p.frames * &pf).unwrap().sum_all().unwrap()
            + (&states * &ps).unwrap().sum_all().unwrap())
        .unwrap();
        (value, t)
    }

    /// Central differences of the probe loss against autograd (train mode: batch statistics),
    /// for weights of the frame head's last layer and of the state head, the latter through two
    /// batch norms and ReLUs. The last layers are linear before the softmax, so a large step
    /// (1e-2) is exact to f32 rounding; the state head's deeper layers need a small step
    /// (3e-4) to stay clear of ReLU kinks, which f32 rounding of the loss (about 1e-6) still
    /// allows. Weights of `deconv3` and below are left out: there the 2048-pixel normalized
    /// maps put many ReLU kinks within any step that f32 resolves, and the differences scatter
    /// by several percent whatever the step.
    #[test]
    fn generator_gradients_match_finite_differences() {
        let mut m = model(0.125, 8);
        let c = clip(2, 15);
        let grads = probe_loss(&mut m, &c).1.backward().unwrap();
        let vars: Vec<(String, Var)> = m.generator_vars().to_vec();
        let picks = [
            ("generator.deconv4.weight", 1e-2, vec![0, 777, 5000, 9999]),
            ("generator.deconv4.bias", 1e-2, vec![0, 12]),
            ("generator.state3.weight", 1e-2, vec![3, 100, 319]),
            ("generator.state3.bias", 1e-2, vec![4]),
            ("generator.state2.weight", 3e-4, vec![7, 200]),
            ("generator.state1.weight", 3e-4, vec![5, 400, 1100]),
        ];
        for (name, eps, idxs) in picks {
            let var = &vars.iter().find(|(n, _)| n == name).unwrap().1;
            let base = flat(var.as_tensor());
            let g = flat(grads.get(var.as_tensor()).unwrap());
            for i in idxs {
                let mut at = |d: f32| {
                    let mut v = base.clone();
                    v[i] += d;
                    var.set(&Tensor::from_vec(v, var.as_tensor().dims(), &Device::Cpu).unwrap())
                        .unwrap();
                    probe_loss(&mut m, &c).0
                };
                let fd = (at(eps) - at(-eps)) / (2.0 * eps as f64);
                let base_t = Tensor::from_vec(base.clone(), var.as_tensor().dims(), &Device::Cpu);
                var.set(&base_t.unwrap()).unwrap();
                let a = g[i] as f64;
                assert!(
                    (fd - a).abs() <= 2e-2 * a.abs().max(fd.abs()).max(1e-1),
                    "{name}[{i}]: {fd} vs {a}"
                );
            }
        }
    }
}
