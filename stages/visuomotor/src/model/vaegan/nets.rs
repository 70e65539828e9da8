//! The encoder, generator and discriminator of `specs/visuomotor.md` ("Models"), for frames of
//! S×S (S a multiple of 16) and width multiplier d (channels 16d … 128d, at least 1 each).

use candle_core::{Result, Tensor, D};
use train::batchnorm::Activation;
use train::Init;

use super::layers::{conv3, conv4_down, deconv2_up, Builder, Layer, Op, Pass};
use super::VaeGanConfig;
use crate::nn::attention::SelfAttention;

/// Channels of the one-hot map injected into the encoder and the generator.
pub const MAP_CHANNELS: usize = 7;
/// Bound of log σ: `log σ = BOUND · tanh(raw / BOUND)`.
pub const LOG_SIGMA_BOUND: f64 = 4.0;

fn lrelu() -> Activation {
    Activation::LeakyRelu
}

/// A linear map from the command's one-hots (N, objects + colours) to a `MAP_CHANNELS` map tiled
/// over `size`×`size`.
fn one_hot_map(layer: &mut Layer, one_hots: &Tensor, size: usize, pass: Pass) -> Result<Tensor> {
    let m = layer.forward(one_hots, pass)?; // (N, 7)
    let (n, c) = m.dims2()?;
    m.reshape((n, c, 1, 1))?.broadcast_as((n, c, size, size))?.contiguous()
}

/// E(x, command) → (μ, log σ), each (N, latent).
pub struct Encoder {
    pub layers: Vec<Layer>,
    /// Index of the layer after which the one-hot map is concatenated.
    map: Layer,
    mu: Layer,
    log_sigma: Layer,
}

impl Encoder {
    pub fn new(init: &mut Init, c: &VaeGanConfig) -> Result<Self> {
        let mut b = Builder { init, net: "encoder", spectral: false };
        let (c16, c32, c64, c128) = (c.ch(16), c.ch(32), c.ch(64), c.ch(128));
        let layers = vec![
            b.layer("conv1", conv3(2), (3, c16, 3), false, lrelu())?,
            b.layer("conv2", conv3(1), (c16, c16, 3), true, lrelu())?,
            b.layer("conv3", conv3(2), (c16, c32, 3), true, lrelu())?,
            b.layer("conv4", conv3(1), (c32, c32, 3), true, lrelu())?,
            b.layer("res1", conv3(1), (c32, c32, 3), true, lrelu())?,
            b.layer("conv5", conv3(2), (c32 + MAP_CHANNELS, c64, 3), true, lrelu())?,
            b.layer("conv6", conv3(1), (c64, c64, 3), true, lrelu())?,
            b.layer("res2", conv3(1), (c64, c64, 3), true, lrelu())?,
            b.layer("conv7", conv3(2), (c64, c128, 3), true, lrelu())?,
        ];
        let flat = c128 * (c.resolution / 16).pow(2);
        let map = b.layer(
            "map",
            Op::Linear,
            (c.classes(), MAP_CHANNELS, 0),
            false,
            Activation::Identity,
        )?;
        let mu = b.layer("mu", Op::Linear, (flat, c.latent, 0), false, Activation::Identity)?;
        let log_sigma =
            b.layer("log_sigma", Op::Linear, (flat, c.latent, 0), false, Activation::Identity)?;
        Ok(Self { layers, map, mu, log_sigma })
    }

    /// Every layer (for the checkpoint's buffers).
    pub fn layers(&self) -> Vec<&Layer> {
        let mut all: Vec<&Layer> = self.layers.iter().collect();
        all.extend([&self.map, &self.mu, &self.log_sigma]);
        all
    }

    pub fn layers_mut(&mut self) -> Vec<&mut Layer> {
        let mut all: Vec<&mut Layer> = self.layers.iter_mut().collect();
        all.extend([&mut self.map, &mut self.mu, &mut self.log_sigma]);
        all
    }

    pub fn forward(
        &mut self,
        x: &Tensor,
        one_hots: &Tensor,
        pass: Pass,
    ) -> Result<(Tensor, Tensor)> {
        let mut h = x.clone();
        for i in 0..self.layers.len() {
            let out = self.layers[i].forward(&h, pass)?;
            h = if self.layers[i].name.contains(".res") { (h + out)? } else { out };
            if i == 4 {
                let size = h.dim(2)?;
                h = Tensor::cat(&[&h, &one_hot_map(&mut self.map, one_hots, size, pass)?], 1)?;
            }
        }
        let flat = h.flatten_from(1)?;
        let mu = self.mu.forward(&flat, pass)?;
        let raw = self.log_sigma.forward(&flat, pass)?;
        let log_sigma = ((raw / LOG_SIGMA_BOUND)?.tanh()? * LOG_SIGMA_BOUND)?;
        Ok((mu, log_sigma))
    }
}

/// G(z, command) → 6 channels in [−1, 1]: 0–2 the masked frame, 3–5 the full frame.
pub struct Generator {
    fc: Layer,
    ups: Vec<Layer>,
    refines: Vec<Layer>,
    map: Layer,
    out: Layer,
    pub attention: Option<SelfAttention>,
    base: usize,
    c128: usize,
}

impl Generator {
    pub fn new(init: &mut Init, c: &VaeGanConfig) -> Result<Self> {
        let spectral = c.gan.spectral_generator();
        let (c16, c32, c64, c128) = (c.ch(16), c.ch(32), c.ch(64), c.ch(128));
        let base = c.resolution / 16;
        let mut b = Builder { init, net: "generator", spectral };
        let relu = Activation::Relu;
        let fc = b.layer("fc", Op::Linear, (c.latent, base * base * c128, 0), true, relu)?;
        let ups = vec![
            b.layer("up1", deconv2_up(), (c128, c64, 2), true, relu)?,
            b.layer("up2", deconv2_up(), (c64, c32, 2), true, relu)?,
            b.layer("up3", deconv2_up(), (c32, c16, 2), true, relu)?,
        ];
        let refines = vec![
            b.layer("refine1", conv3(1), (c64 + MAP_CHANNELS, c64, 3), true, relu)?,
            b.layer("refine2", conv3(1), (c32, c32, 3), true, relu)?,
            b.layer("refine3", conv3(1), (c16, c16, 3), true, relu)?,
        ];
        let map = b.layer(
            "map",
            Op::Linear,
            (c.classes(), MAP_CHANNELS, 0),
            false,
            Activation::Identity,
        )?;
        let out = b.layer("out", deconv2_up(), (c16, 6, 2), false, Activation::Identity)?;
        let attention = if c.gan.attention() {
            Some(SelfAttention::new(b.init, "generator.attention", c32.max(8))?)
        } else {
            None
        };
        Ok(Self { fc, ups, refines, map, out, attention, base, c128 })
    }

    /// Every layer (for the checkpoint's buffers).
    pub fn layers(&self) -> Vec<&Layer> {
        let mut all: Vec<&Layer> = vec![&self.fc];
        all.extend(self.ups.iter());
        all.extend(self.refines.iter());
        all.extend([&self.map, &self.out]);
        all
    }

    pub fn layers_mut(&mut self) -> Vec<&mut Layer> {
        let mut all: Vec<&mut Layer> = vec![&mut self.fc];
        all.extend(self.ups.iter_mut());
        all.extend(self.refines.iter_mut());
        all.extend([&mut self.map, &mut self.out]);
        all
    }

    pub fn forward(&mut self, z: &Tensor, one_hots: &Tensor, pass: Pass) -> Result<Tensor> {
        let n = z.dim(0)?;
        let mut h = self.fc.forward(z, pass)?.reshape((n, self.c128, self.base, self.base))?;
        for i in 0..3 {
            h = self.ups[i].forward(&h, pass)?;
            let input = if i == 0 {
                // The one-hot map at 1/8 resolution.
                let size = h.dim(2)?;
                Tensor::cat(&[&h, &one_hot_map(&mut self.map, one_hots, size, pass)?], 1)?
            } else {
                h.clone()
            };
            h = (&h + self.refines[i].forward(&input, pass)?)?;
            if i == 1 {
                if let Some(a) = &self.attention {
                    // At 1/4 resolution (16×16 for 64×64 frames).
                    if h.dim(1)? >= 8 {
                        h = a.forward_frozen(&h, pass.frozen)?;
                    }
                }
            }
        }
        self.out.forward_tanh(&h, pass)
    }
}

/// D(image) → per head (0: masked, 1: full) object logits (N, 1 + objects) and colour logits
/// (N, 1 + colours), class 0 = fake; and the trunk's feature map for feature matching.
pub struct Discriminator {
    trunk: Vec<Layer>,
    heads: Vec<[Layer; 2]>,
    pub attention: Option<SelfAttention>,
}

/// What D says of a batch of images through one head.
pub struct Judgement {
    pub objects: Tensor,
    pub colours: Tensor,
    /// The trunk's features after the third stage (N, 64d, S/8, S/8).
    pub features: Tensor,
}

impl Discriminator {
    pub fn new(init: &mut Init, c: &VaeGanConfig) -> Result<Self> {
        let spectral = c.gan.spectral_discriminator();
        let (c16, c32, c64, c128) = (c.ch(16), c.ch(32), c.ch(64), c.ch(128));
        let mut b = Builder { init, net: "discriminator", spectral };
        let trunk = vec![
            b.layer("conv1", conv4_down(), (3, c16, 4), false, lrelu())?,
            b.layer("conv2", conv4_down(), (c16, c32, 4), false, lrelu())?,
            b.layer("res2", conv3(1), (c32, c32, 3), false, lrelu())?,
            b.layer("conv3", conv4_down(), (c32, c64, 4), false, lrelu())?,
            b.layer("res3", conv3(1), (c64, c64, 3), false, lrelu())?,
            b.layer("conv4", conv4_down(), (c64, c128, 4), false, lrelu())?,
        ];
        let flat = c128 * (c.resolution / 16).pow(2);
        let mut heads = Vec::new();
        for head in ["masked", "full"] {
            let id = Activation::Identity;
            heads.push([
                b.layer(
                    &format!("{head}.objects"),
                    Op::Linear,
                    (flat, 1 + c.objects, 0),
                    false,
                    id,
                )?,
                b.layer(
                    &format!("{head}.colours"),
                    Op::Linear,
                    (flat, 1 + c.colours, 0),
                    false,
                    id,
                )?,
            ]);
        }
        let attention = if c.gan.attention() {
            Some(SelfAttention::new(b.init, "discriminator.attention", c32.max(8))?)
        } else {
            None
        };
        Ok(Self { trunk, heads, attention })
    }

    /// Every layer (for the checkpoint's buffers).
    pub fn layers(&self) -> Vec<&Layer> {
        let mut all: Vec<&Layer> = self.trunk.iter().collect();
        for [a, b] in self.heads.iter() {
            all.extend([a, b]);
        }
        all
    }

    pub fn layers_mut(&mut self) -> Vec<&mut Layer> {
        let mut all: Vec<&mut Layer> = self.trunk.iter_mut().collect();
        for [a, b] in self.heads.iter_mut() {
            all.extend([a, b]);
        }
        all
    }

    /// `head` 0 judges masked frames, 1 full frames. With a frozen `pass` (the E/G step) D's
    /// variables take no gradient.
    pub fn forward(&mut self, x: &Tensor, head: usize, pass: Pass) -> Result<Judgement> {
        let mut h = x.clone();
        let mut features = None;
        for layer in self.trunk.iter_mut() {
            let out = layer.forward(&h, pass)?;
            let residual = layer.name.contains(".res");
            h = if residual { (h + out)? } else { out };
            if layer.name.ends_with("res2") {
                if let Some(a) = &self.attention {
                    if h.dim(1)? >= 8 {
                        h = a.forward_frozen(&h, pass.frozen)?;
                    }
                }
            }
            if layer.name.ends_with("res3") {
                features = Some(h.clone());
            }
        }
        let flat = h.flatten_from(1)?;
        let [objects, colours] = &mut self.heads[head];
        Ok(Judgement {
            objects: objects.forward(&flat, pass)?,
            colours: colours.forward(&flat, pass)?,
            features: features.expect("the trunk has a res3 stage"),
        })
    }
}

/// The realness score of logits with class 0 = fake: `logsumexp(logits[1..]) − logits[0]`
/// (the log-odds of "some real class" against "fake"), what the hinge variants hinge on.
pub fn realness(logits: &Tensor) -> Result<Tensor> {
    let k = logits.dim(D::Minus1)?;
    crate::nn::mdn::log_sum_exp(&logits.narrow(1, 1, k - 1)?)?
        - logits.narrow(1, 0, 1)?.squeeze(1)?
}
