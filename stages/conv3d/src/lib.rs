//! 3-D convolution and transposed convolution on candle tensors, with autograd.
//!
//! candle 0.11 has no 3-D convolution; this crate adds [`conv3d`] and [`conv_transpose3d`] as
//! candle custom ops with a vol2col + GEMM CPU kernel (the `gemm` crate that candle's own matmul
//! uses), parallel over the batch with rayon, and backward passes expressed through each other.
//!
//! Conventions (those of PyTorch):
//! - tensors are NCDHW: the input is `(N, C_in, D, H, W)`;
//! - the `conv3d` weight is `(C_out, C_in, kd, kh, kw)`; the `conv_transpose3d` weight is
//!   `(C_in, C_out, kd, kh, kw)` (PyTorch's layout for transposed convolutions);
//! - [`conv3d_with`] and [`conv_transpose3d_with`] take a kernel of any shape (from the weight)
//!   and per-axis stride, padding and dilation ([`Conv3dConfig`], [`ConvTranspose3dConfig`]);
//!   [`conv3d`] and [`conv_transpose3d`] are the cubic case (one stride and padding for all
//!   three axes, no dilation) that the 3D-DCGAN uses; [`conv2d`] and [`conv_transpose2d`] are
//!   the same kernels on NCHW tensors (a depth-1 axis);
//! - there are no groups and no bias: add the bias outside with a broadcast add; output sizes
//!   are PyTorch's;
//! - f32 and f64 are supported (both arguments the same dtype); non-contiguous inputs are made
//!   contiguous first.
//!
//! Results do not depend on the number of rayon threads: every output element is computed by
//! one sequential code path, and the weight gradient's sum over the batch uses fixed groups.
//!
//! On other devices (CUDA) the same maps are composed of candle tensor ops ([`tensor_ops`]: a
//! gather by a precomputed index and a batched GEMM), so nothing leaves the device.

mod conv2d;
mod gather;
mod geom;
mod kernel;
mod matmul;
mod op;

pub use conv2d::{conv2d, conv_transpose2d, Conv2dConfig, ConvTranspose2dConfig};
pub use matmul::matmul;

use candle_core::{bail, DType, Result, Tensor};
use geom::{conv_out_len, conv_transpose_out_len, Geometry};
use op::ConvOp;

/// Stride and padding of [`conv3d`], the same along D, H and W (the cubic case; see
/// [`Conv3dConfig`] for per-axis values and dilation).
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

/// Per-axis stride, padding and dilation of [`conv3d_with`], in (D, H, W) order; the kernel
/// size comes from the weight. The default is stride 1, no padding, dilation 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv3dConfig {
    pub stride: [usize; 3],
    pub padding: [usize; 3],
    pub dilation: [usize; 3],
}

impl Default for Conv3dConfig {
    fn default() -> Self {
        Self { stride: [1; 3], padding: [0; 3], dilation: [1; 3] }
    }
}

impl From<Conv3dParams> for Conv3dConfig {
    fn from(p: Conv3dParams) -> Self {
        Self { stride: [p.stride; 3], padding: [p.padding; 3], dilation: [1; 3] }
    }
}

/// Per-axis stride, padding, output padding and dilation of [`conv_transpose3d_with`], in
/// (D, H, W) order. `output_padding[a]` must be smaller than `stride[a]` or `dilation[a]`, as
/// in PyTorch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvTranspose3dConfig {
    pub stride: [usize; 3],
    pub padding: [usize; 3],
    pub output_padding: [usize; 3],
    pub dilation: [usize; 3],
}

impl Default for ConvTranspose3dConfig {
    fn default() -> Self {
        Self { stride: [1; 3], padding: [0; 3], output_padding: [0; 3], dilation: [1; 3] }
    }
}

impl From<ConvTranspose3dParams> for ConvTranspose3dConfig {
    fn from(p: ConvTranspose3dParams) -> Self {
        Self {
            stride: [p.stride; 3],
            padding: [p.padding; 3],
            output_padding: [p.output_padding; 3],
            dilation: [1; 3],
        }
    }
}

/// The five dimensions of an NCDHW tensor.
fn dims5(t: &Tensor, what: &str) -> Result<[usize; 5]> {
    match t.dims() {
        &[a, b, c, d, e] => Ok([a, b, c, d, e]),
        other => bail!("{what} must have 5 dimensions, got shape {other:?}"),
    }
}

/// Refuses dtypes other than f32 and f64, both the same (what the CPU kernels and the device
/// path take).
fn check_dtypes(x: &Tensor, w: &Tensor, what: &str) -> Result<()> {
    match (x.dtype(), w.dtype()) {
        (DType::F32, DType::F32) | (DType::F64, DType::F64) => Ok(()),
        (a, b) => bail!("{what}: unsupported dtypes {a:?} and {b:?} (f32 or f64, both the same)"),
    }
}

/// Refuses a weight `(a, b, kd, kh, kw)` whose kernel is not cubic.
fn require_cubic(w: &Tensor, what: &str) -> Result<()> {
    let wd = dims5(w, what)?;
    if wd[3] != wd[2] || wd[4] != wd[2] {
        bail!("{what}: the kernel must be cubic, got {:?}", &wd[2..]);
    }
    Ok(())
}

/// 3-D convolution of `x` `(N, C_in, D, H, W)` with a cubic `w` `(C_out, C_in, k, k, k)`,
/// giving `(N, C_out, D', H', W')` with `D' = (D + 2·padding − k) / stride + 1`.
/// [`conv3d_with`] is the general form.
pub fn conv3d(x: &Tensor, w: &Tensor, p: Conv3dParams) -> Result<Tensor> {
    require_cubic(w, "conv3d weight")?;
    conv3d_with(x, w, &p.into())
}

/// 3-D convolution of `x` `(N, C_in, D, H, W)` with `w` `(C_out, C_in, kd, kh, kw)` and
/// per-axis stride `s`, padding `p` and dilation `e`, giving `(N, C_out, D', H', W')` with
/// `D' = (D + 2·p − e·(kd − 1) − 1) / s + 1` along each axis (PyTorch's formula).
pub fn conv3d_with(x: &Tensor, w: &Tensor, c: &Conv3dConfig) -> Result<Tensor> {
    let g = conv_geometry(x, w, c)?;
    if x.device().is_cpu() {
        x.contiguous()?.apply_op2(&w.contiguous()?, ConvOp::fwd(g))
    } else {
        gather::fwd(x, w, &g)
    }
}

/// The geometry of `conv3d_with(x, w, c)`, or an error naming what does not fit.
fn conv_geometry(x: &Tensor, w: &Tensor, c: &Conv3dConfig) -> Result<Geometry> {
    let xd = dims5(x, "conv3d input")?;
    let wd = dims5(w, "conv3d weight")?;
    if wd[1] != xd[1] {
        bail!("conv3d: the input has {} channels but the weight {:?} expects {}", xd[1], wd, wd[1]);
    }
    check_dtypes(x, w, "conv3d")?;
    let k = [wd[2], wd[3], wd[4]];
    let mut small = [0; 3];
    for a in 0..3 {
        small[a] = conv_out_len(xd[2 + a], k[a], c.stride[a], c.padding[a], c.dilation[a])?;
    }
    let g = Geometry {
        cin: xd[1],
        cout: wd[0],
        big: [xd[2], xd[3], xd[4]],
        small,
        k,
        stride: c.stride,
        padding: c.padding,
        dilation: c.dilation,
    };
    g.check()?;
    Ok(g)
}

/// Transposed 3-D convolution of `x` `(N, C_in, D, H, W)` with a cubic `w`
/// `(C_in, C_out, k, k, k)`, giving `(N, C_out, D', H', W')` with
/// `D' = (D − 1)·stride − 2·padding + k + output_padding`. It is the adjoint (in its input) of
/// `conv3d` with the same weight, stride and padding. [`conv_transpose3d_with`] is the general
/// form.
pub fn conv_transpose3d(x: &Tensor, w: &Tensor, p: ConvTranspose3dParams) -> Result<Tensor> {
    require_cubic(w, "conv_transpose3d weight")?;
    conv_transpose3d_with(x, w, &p.into())
}

/// Transposed 3-D convolution of `x` `(N, C_in, D, H, W)` with `w` `(C_in, C_out, kd, kh, kw)`
/// and per-axis stride `s`, padding `p`, output padding `q` and dilation `e`, giving
/// `(N, C_out, D', H', W')` with `D' = (D − 1)·s − 2·p + e·(kd − 1) + q + 1` along each axis
/// (PyTorch's formula): the adjoint in its input of [`conv3d_with`] with the same weight and
/// configuration, onto the larger size that `q` picks.
pub fn conv_transpose3d_with(x: &Tensor, w: &Tensor, c: &ConvTranspose3dConfig) -> Result<Tensor> {
    let g = conv_transpose_geometry(x, w, c)?;
    if x.device().is_cpu() {
        x.contiguous()?.apply_op2(&w.contiguous()?, ConvOp::bwd_data(g))
    } else {
        gather::bwd_data(x, w, &g)
    }
}

/// The geometry of `conv_transpose3d_with(x, w, c)`, or an error naming what does not fit.
fn conv_transpose_geometry(x: &Tensor, w: &Tensor, c: &ConvTranspose3dConfig) -> Result<Geometry> {
    let xd = dims5(x, "conv_transpose3d input")?;
    let wd = dims5(w, "conv_transpose3d weight")?;
    if wd[0] != xd[1] {
        bail!(
            "conv_transpose3d: the input has {} channels but the weight {:?} expects {}",
            xd[1],
            wd,
            wd[0]
        );
    }
    check_dtypes(x, w, "conv_transpose3d")?;
    let k = [wd[2], wd[3], wd[4]];
    let mut big = [0; 3];
    for a in 0..3 {
        let (s, p, q, e) = (c.stride[a], c.padding[a], c.output_padding[a], c.dilation[a]);
        big[a] = conv_transpose_out_len(xd[2 + a], k[a], s, p, q, e)?;
    }
    // The underlying convolution maps the big side (our output, C_out channels) to the small
    // side (our input, C_in channels); its weight (C_in, C_out, k) is exactly `w`.
    let g = Geometry {
        cin: wd[1],
        cout: wd[0],
        big,
        small: [xd[2], xd[3], xd[4]],
        k,
        stride: c.stride,
        padding: c.padding,
        dilation: c.dilation,
    };
    g.check()?;
    Ok(g)
}

/// The same two convolutions composed of candle tensor ops (a gather by a precomputed index
/// and a batched GEMM), whatever the device: the path that [`conv3d_with`] and
/// [`conv_transpose3d_with`] take on CUDA, where nothing leaves the device and candle's
/// autograd differentiates it. On the CPU they give the custom kernels' results to rounding,
/// which is how the tests check the device path on machines without a GPU; there the custom
/// kernels are faster and use less memory (the columns of a whole batch are materialized).
pub mod tensor_ops {
    use super::*;

    /// [`super::conv3d_with`] through tensor ops.
    pub fn conv3d_with(x: &Tensor, w: &Tensor, c: &Conv3dConfig) -> Result<Tensor> {
        gather::fwd(x, w, &conv_geometry(x, w, c)?)
    }

    /// [`super::conv_transpose3d_with`] through tensor ops.
    pub fn conv_transpose3d_with(
        x: &Tensor,
        w: &Tensor,
        c: &ConvTranspose3dConfig,
    ) -> Result<Tensor> {
        gather::bwd_data(x, w, &conv_transpose_geometry(x, w, c)?)
    }
}
