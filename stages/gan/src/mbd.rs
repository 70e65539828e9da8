//! Minibatch discrimination (Salimans et al. 2016, "Improved techniques for training GANs"), as
//! in their reference implementation: a learned tensor T ∈ ℝ^{A×B×C}, weight-normalized over the
//! input axis A (T = θ · exp(s) / ‖θ‖ per kernel entry (b, c)), maps the features fᵢ ∈ ℝᴬ to
//! Mᵢ ∈ ℝ^{B×C}; c_b(i, j) = exp(−‖M_{i,b} − M_{j,b}‖₁); o(i)_b = Σ_{j≠i} c_b(i, j) + bias_b,
//! the bias initialized at −1; the output is [fᵢ, o(i)].
//!
//! The weight normalization is applied after the matrix product (x·θ, then scaled per column),
//! which is the same function without materializing the normalized tensor. Composed of candle
//! ops, so autograd works through it on every device.

use candle_core::{Result, Tensor, Var, D};

/// The layer's parameters: θ (A, B, C), the log of the weight-norm scale (B, C), the bias (B).
pub struct MinibatchDiscrimination {
    pub theta: Var,
    pub log_scale: Var,
    pub bias: Var,
}

impl MinibatchDiscrimination {
    /// (A, B, C).
    pub fn dims(&self) -> (usize, usize, usize) {
        let d = self.theta.as_tensor().dims();
        (d[0], d[1], d[2])
    }

    /// `x` (N, A) → (N, A + B). With `frozen`, the parameters take no gradient.
    pub fn forward(&self, x: &Tensor, frozen: bool) -> Result<Tensor> {
        let pick = |v: &Var| if frozen { v.as_detached_tensor() } else { v.as_tensor().clone() };
        mbd(x, &pick(&self.theta), &pick(&self.log_scale), &pick(&self.bias))
    }
}

/// The function itself, on plain tensors (for the layer and for finite-difference tests).
pub fn mbd(x: &Tensor, theta: &Tensor, log_scale: &Tensor, bias: &Tensor) -> Result<Tensor> {
    let (a, b, c) = theta.dims3()?;
    let n = x.dim(0)?;
    let norm = theta.sqr()?.sum_keepdim(0)?.sqrt()?.reshape((1, b * c))?;
    let scale = (log_scale.exp()?.reshape((1, b * c))? / norm)?;
    let m = x.matmul(&theta.reshape((a, b * c))?)?.broadcast_mul(&scale)?.reshape((n, b, c))?;
    let diff = m.unsqueeze(1)?.broadcast_sub(&m.unsqueeze(0)?)?; // (N, N, B, C)
    let l1 = diff.abs()?.sum(D::Minus1)?; // (N, N, B)
    let eye = Tensor::eye(n, x.dtype(), x.device())?;
    let mask = (1.0 - eye)?.reshape((n, n, 1))?;
    let close = l1.neg()?.exp()?.broadcast_mul(&mask)?;
    let o = close.sum(1)?.broadcast_add(&bias.reshape((1, b))?)?; // (N, B)
    Tensor::cat(&[x, &o], 1)
}
