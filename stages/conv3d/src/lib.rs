//! 3-D convolution and transposed convolution on candle tensors, with autograd.
//!
//! candle 0.11 has no 3-D convolution; this crate adds [`conv3d`] and [`conv_transpose3d`] as
//! candle custom ops with a vol2col + GEMM CPU kernel (the `gemm` crate that candle's own matmul
//! uses), parallel over the batch with rayon, and backward passes expressed through each other.
//!
//! Conventions (those of PyTorch):
//! - tensors are NCDHW: the input is `(N, C_in, D, H, W)`;
//! - the `conv3d` weight is `(C_out, C_in, k, k, k)`; the `conv_transpose3d` weight is
//!   `(C_in, C_out, k, k, k)` (PyTorch's layout for transposed convolutions);
//! - kernels, strides and paddings are cubic (one number for all three axes), there is no
//!   dilation and there are no groups; output sizes are PyTorch's;
//! - there is no bias: add it outside with a broadcast add;
//! - f32 and f64 are supported (both arguments the same dtype); non-contiguous inputs are made
//!   contiguous first.
//!
//! Results do not depend on the number of rayon threads: every output element is computed by
//! one sequential code path, and the weight gradient's sum over the batch uses fixed groups.
//!
//! On CUDA devices the op copies its arguments to the host, runs the CPU kernel and copies the
//! result back (correct, not fast).

mod geom;
mod kernel;
mod matmul;
mod op;

pub use matmul::matmul;

use candle_core::{bail, Result, Tensor};
use geom::{conv_out_len, conv_transpose_out_len, Geometry};
use op::ConvOp;

/// Stride and padding of [`conv3d`], the same along D, H and W.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv3dParams {
    pub stride: usize,
    pub padding: usize,
}

impl Default for Conv3dParams {
    fn default() -> Self {
        Self { stride: 1, padding: 0 }
    }
}

/// Stride, padding and output padding of [`conv_transpose3d`], the same along D, H and W.
/// `output_padding` (smaller than `stride`) adds that many voxels at the high end of each axis,
/// as in PyTorch, to pick one of the input sizes that a strided convolution maps to one size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvTranspose3dParams {
    pub stride: usize,
    pub padding: usize,
    pub output_padding: usize,
}

impl Default for ConvTranspose3dParams {
    fn default() -> Self {
        Self { stride: 1, padding: 0, output_padding: 0 }
    }
}

/// The five dimensions of an NCDHW tensor.
fn dims5(t: &Tensor, what: &str) -> Result<[usize; 5]> {
    match t.dims() {
        &[a, b, c, d, e] => Ok([a, b, c, d, e]),
        other => bail!("{what} must have 5 dimensions, got shape {other:?}"),
    }
}

/// The cubic kernel size of a weight `(a, b, k, k, k)`.
fn cubic_kernel(w: [usize; 5], what: &str) -> Result<usize> {
    let k = w[2];
    if w[3] != k || w[4] != k {
        bail!("{what}: the kernel must be cubic, got {:?}", &w[2..]);
    }
    Ok(k)
}

/// 3-D convolution of `x` `(N, C_in, D, H, W)` with `w` `(C_out, C_in, k, k, k)`, giving
/// `(N, C_out, D', H', W')` with `D' = (D + 2·padding − k) / stride + 1`.
pub fn conv3d(x: &Tensor, w: &Tensor, p: Conv3dParams) -> Result<Tensor> {
    let xd = dims5(x, "conv3d input")?;
    let wd = dims5(w, "conv3d weight")?;
    let k = cubic_kernel(wd, "conv3d weight")?;
    if wd[1] != xd[1] {
        bail!("conv3d: the input has {} channels but the weight {:?} expects {}", xd[1], wd, wd[1]);
    }
    let small = [
        conv_out_len(xd[2], k, p.stride, p.padding)?,
        conv_out_len(xd[3], k, p.stride, p.padding)?,
        conv_out_len(xd[4], k, p.stride, p.padding)?,
    ];
    let g = Geometry {
        cin: xd[1],
        cout: wd[0],
        big: [xd[2], xd[3], xd[4]],
        small,
        k,
        stride: p.stride,
        padding: p.padding,
    };
    g.check()?;
    x.contiguous()?.apply_op2(&w.contiguous()?, ConvOp::fwd(g))
}

/// Transposed 3-D convolution of `x` `(N, C_in, D, H, W)` with `w` `(C_in, C_out, k, k, k)`,
/// giving `(N, C_out, D', H', W')` with
/// `D' = (D − 1)·stride − 2·padding + k + output_padding`. It is the adjoint (in its input) of
/// `conv3d` with the same weight, stride and padding.
pub fn conv_transpose3d(x: &Tensor, w: &Tensor, p: ConvTranspose3dParams) -> Result<Tensor> {
    let xd = dims5(x, "conv_transpose3d input")?;
    let wd = dims5(w, "conv_transpose3d weight")?;
    let k = cubic_kernel(wd, "conv_transpose3d weight")?;
    if wd[0] != xd[1] {
        bail!(
            "conv_transpose3d: the input has {} channels but the weight {:?} expects {}",
            xd[1],
            wd,
            wd[0]
        );
    }
    let out = |len| conv_transpose_out_len(len, k, p.stride, p.padding, p.output_padding);
    let big = [out(xd[2])?, out(xd[3])?, out(xd[4])?];
    // The underlying convolution maps the big side (our output, C_out channels) to the small
    // side (our input, C_in channels); its weight (C_in, C_out, k³) is exactly `w`.
    let g = Geometry {
        cin: wd[1],
        cout: wd[0],
        big,
        small: [xd[2], xd[3], xd[4]],
        k,
        stride: p.stride,
        padding: p.padding,
    };
    g.check()?;
    x.contiguous()?.apply_op2(&w.contiguous()?, ConvOp::bwd_data(g))
}
