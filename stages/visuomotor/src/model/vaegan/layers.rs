//! The layers the three networks are made of: convolutions (plain or transposed) and linear
//! maps, each optionally spectrally normalized, and batch norm (or the bias) fused with the
//! activation.

use candle_core::{Result, Tensor, Var};
use conv3d::{conv2d, conv_transpose2d, Conv2dConfig, ConvTranspose2dConfig};
use train::batchnorm::{bn_forward, Activation, BatchNorm, BatchNormInit};
use train::bias_act::bias_act;
use train::{Init, Mode};

use crate::nn::spectral::SpectralNorm;

/// What a layer computes before its bias.
#[derive(Clone, Copy, Debug)]
pub enum Op {
    Conv(Conv2dConfig),
    Deconv(ConvTranspose2dConfig),
    /// `x (N, in) · Wᵀ` with W (out, in).
    Linear,
}

/// A layer's weight and bias, its spectral normalization when the variant has one, and its
/// batch norm (which replaces the bias) when it has one.
pub struct Layer {
    pub name: String,
    pub op: Op,
    pub weight: Var,
    pub bias: Option<Var>,
    pub sn: Option<SpectralNorm>,
    pub bn: Option<BatchNorm>,
    pub act: Activation,
}

/// How a pass runs: batch-norm mode and whether spectral normalization takes its power step
/// (`mode`), and whether the layers' variables take gradients.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pass {
    pub mode: Mode,
    /// The variables take no gradient, gradients still flow to the input: the discriminator
    /// judging fakes in the E/G step, whose backward then skips D's weight gradients.
    pub frozen: bool,
}

impl Pass {
    pub const TRAIN: Pass = Pass { mode: Mode::Train, frozen: false };
    pub const EVAL: Pass = Pass { mode: Mode::Eval, frozen: false };
    /// Training mode with the variables frozen (D in the E/G step).
    pub const FROZEN: Pass = Pass { mode: Mode::Train, frozen: true };
}

/// `v`'s tensor, detached when `frozen`.
pub fn tensor_of(v: &Var, frozen: bool) -> Tensor {
    if frozen {
        v.as_detached_tensor()
    } else {
        v.as_tensor().clone()
    }
}

/// Builds layers of one network with seeded weights (N(0, 0.02²), the DCGAN convention).
pub struct Builder<'a, 'd> {
    pub init: &'a mut Init<'d>,
    pub net: &'static str,
    pub spectral: bool,
}

impl Builder<'_, '_> {
    /// A k×k convolution `cin → cout` (`Op::Conv`), transposed (`Op::Deconv`: weight
    /// (cin, cout, k, k)) or linear (`k` ignored), with batch norm when `bn`.
    pub fn layer(
        &mut self,
        name: &str,
        op: Op,
        (cin, cout, k): (usize, usize, usize),
        bn: bool,
        act: Activation,
    ) -> Result<Layer> {
        let full = format!("{}.{name}", self.net);
        let shape: Vec<usize> = match op {
            Op::Conv(_) => vec![cout, cin, k, k],
            Op::Deconv(_) => vec![cin, cout, k, k],
            Op::Linear => vec![cout, cin],
        };
        let weight = self.init.normal(&format!("{full}.weight"), &shape, 0.0, 0.02)?;
        let (bias, bn) = if bn {
            (None, Some(self.init.batch_norm(&format!("{full}.bn"), cout)?.1))
        } else {
            (Some(self.init.constant(&format!("{full}.bias"), &[cout], 0.0)?), None)
        };
        let sn = if self.spectral {
            // The power iteration's start, seeded by the layer's name. For a transposed
            // convolution the normalized matrix is (cin, cout·k·k), as PyTorch's spectral_norm
            // sees a ConvTranspose2d weight.
            let rows = shape[0];
            let u0 = train::rng::normal(
                &mut train::rng::stream(self.init.seed, &format!("sn/{full}"), 0),
                rows,
                0.0,
                1.0,
            );
            Some(SpectralNorm::new(&Tensor::from_vec(u0, rows, self.init.device)?)?)
        } else {
            None
        };
        Ok(Layer { name: full, op, weight, bias, sn, bn, act })
    }
}

impl Layer {
    /// The weight the layer applies: divided by its spectral norm estimate (one power step in
    /// training, none in evaluation) when it has one.
    pub fn effective_weight(&mut self, pass: Pass) -> Result<Tensor> {
        let w = tensor_of(&self.weight, pass.frozen);
        match (&mut self.sn, pass.mode) {
            (Some(sn), Mode::Train) => sn.step(&w),
            (Some(sn), Mode::Eval) => sn.apply(&w),
            (None, _) => Ok(w),
        }
    }

    /// The convolution or linear map with the effective weight, before bias or batch norm.
    fn apply_weight(&mut self, x: &Tensor, pass: Pass) -> Result<Tensor> {
        let w = self.effective_weight(pass)?;
        match &self.op {
            Op::Conv(c) => conv2d(x, &w, c),
            Op::Deconv(c) => conv_transpose2d(x, &w, c),
            Op::Linear => x.matmul(&w.t()?),
        }
    }

    /// `tanh` of the layer's output (the generator's last layer): for a layer with a bias and
    /// no activation, the bias and the tanh as one op ([`train::bias_act::bias_act`]).
    pub fn forward_tanh(&mut self, x: &Tensor, pass: Pass) -> Result<Tensor> {
        match (&self.bias, &self.bn, self.act) {
            (Some(_), None, Activation::Identity) => {
                let h = self.apply_weight(x, pass)?;
                let b = self.bias.as_ref().expect("matched above");
                train::bias_act::bias_act(&h, &tensor_of(b, pass.frozen), Activation::Tanh)
            }
            _ => self.forward(x, pass)?.tanh(),
        }
    }

    pub fn forward(&mut self, x: &Tensor, pass: Pass) -> Result<Tensor> {
        let h = self.apply_weight(x, pass)?;
        if let Some(bn) = &mut self.bn {
            if matches!(self.op, Op::Linear) {
                // Batch norm over features: (N, C) as (N, C, 1, 1).
                let (n, c) = h.dims2()?;
                let h = h.reshape((n, c, 1, 1))?;
                return bn_forward(bn, &h, self.act, pass.mode, pass.frozen)?.reshape((n, c));
            }
            return bn_forward(bn, &h, self.act, pass.mode, pass.frozen);
        }
        match &self.bias {
            Some(b) => bias_act(&h, &tensor_of(b, pass.frozen), self.act),
            None => self.act.apply_tensor(&h),
        }
    }
}

/// A 3×3 convolution keeping the size, with stride `s` (padding 1).
pub fn conv3(s: usize) -> Op {
    Op::Conv(Conv2dConfig { stride: [s; 2], padding: [1; 2], dilation: [1; 2] })
}

/// A 4×4 convolution halving the size (stride 2, padding 1).
pub fn conv4_down() -> Op {
    Op::Conv(Conv2dConfig { stride: [2; 2], padding: [1; 2], dilation: [1; 2] })
}

/// A 2×2 transposed convolution doubling the size (stride 2).
pub fn deconv2_up() -> Op {
    Op::Deconv(ConvTranspose2dConfig { stride: [2; 2], ..Default::default() })
}
