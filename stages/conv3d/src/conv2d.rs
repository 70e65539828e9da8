//! 2-D convolution and transposed convolution on NCHW tensors: the 3-D kernels with a depth-1
//! axis (a free reshape), so that the 2-D video models get the same vol2col + GEMM kernels and
//! backward passes as the 3-D ones (candle's own `conv_transpose2d` is a direct loop, and its
//! `conv2d` backward goes through it).

use crate::{conv3d_with, conv_transpose3d_with, Conv3dConfig, ConvTranspose3dConfig};
use candle_core::{bail, Result, Tensor};

/// Per-axis stride, padding and dilation of [`conv2d`], in (H, W) order. The default is stride
/// 1, no padding, dilation 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dConfig {
    pub stride: [usize; 2],
    pub padding: [usize; 2],
    pub dilation: [usize; 2],
}

impl Default for Conv2dConfig {
    fn default() -> Self {
        Self { stride: [1; 2], padding: [0; 2], dilation: [1; 2] }
    }
}

/// Per-axis stride, padding, output padding and dilation of [`conv_transpose2d`], in (H, W)
/// order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvTranspose2dConfig {
    pub stride: [usize; 2],
    pub padding: [usize; 2],
    pub output_padding: [usize; 2],
    pub dilation: [usize; 2],
}

impl Default for ConvTranspose2dConfig {
    fn default() -> Self {
        Self { stride: [1; 2], padding: [0; 2], output_padding: [0; 2], dilation: [1; 2] }
    }
}

/// A depth-1 NCDHW view of an NCHW tensor.
fn depth1(t: &Tensor, what: &str) -> Result<Tensor> {
    if t.rank() != 4 {
        bail!("{what} must have 4 dimensions, got shape {:?}", t.dims());
    }
    t.unsqueeze(2)
}

/// 2-D convolution of `x` `(N, C_in, H, W)` with `w` `(C_out, C_in, kh, kw)`, giving
/// `(N, C_out, H', W')` with PyTorch's output sizes.
pub fn conv2d(x: &Tensor, w: &Tensor, c: &Conv2dConfig) -> Result<Tensor> {
    let c3 = Conv3dConfig {
        stride: [1, c.stride[0], c.stride[1]],
        padding: [0, c.padding[0], c.padding[1]],
        dilation: [1, c.dilation[0], c.dilation[1]],
    };
    conv3d_with(&depth1(x, "conv2d input")?, &depth1(w, "conv2d weight")?, &c3)?.squeeze(2)
}

/// Transposed 2-D convolution of `x` `(N, C_in, H, W)` with `w` `(C_in, C_out, kh, kw)`
/// (PyTorch's layout), giving `(N, C_out, H', W')` with PyTorch's output sizes: the adjoint in
/// its input of [`conv2d`] with the same weight and configuration.
pub fn conv_transpose2d(x: &Tensor, w: &Tensor, c: &ConvTranspose2dConfig) -> Result<Tensor> {
    let c3 = ConvTranspose3dConfig {
        stride: [1, c.stride[0], c.stride[1]],
        padding: [0, c.padding[0], c.padding[1]],
        output_padding: [0, c.output_padding[0], c.output_padding[1]],
        dilation: [1, c.dilation[0], c.dilation[1]],
    };
    let x5 = depth1(x, "conv_transpose2d input")?;
    conv_transpose3d_with(&x5, &depth1(w, "conv_transpose2d weight")?, &c3)?.squeeze(2)
}
