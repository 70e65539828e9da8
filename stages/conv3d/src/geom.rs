//! The geometry of one 3-D convolution, shared by the forward op and both of its adjoints.
//!
//! A convolution maps a "big" volume (the conv's input, `cin` channels) to a "small" volume
//! (its output, `cout` channels). The transposed convolution is the adjoint map from small to big
//! with the same geometry, which is why one [`Geometry`] describes both: for `conv3d` the big side
//! is the input, for `conv_transpose3d` it is the output.

use candle_core::{bail, Result};

/// Sizes of one convolution with a cubic kernel, stride and padding (no dilation, no groups).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Geometry {
    /// Channels of the big side (the conv's input).
    pub cin: usize,
    /// Channels of the small side (the conv's output).
    pub cout: usize,
    /// Spatial size (D, H, W) of the big side.
    pub big: [usize; 3],
    /// Spatial size (D, H, W) of the small side.
    pub small: [usize; 3],
    /// Kernel edge length.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on every face of the big side.
    pub padding: usize,
}

impl Geometry {
    /// Voxels of one channel of the big side.
    pub fn big_len(&self) -> usize {
        self.big.iter().product()
    }

    /// Voxels of one channel of the small side.
    pub fn small_len(&self) -> usize {
        self.small.iter().product()
    }

    /// Rows of the vol2col matrix: `cin * k³`.
    pub fn col_rows(&self) -> usize {
        self.cin * self.k * self.k * self.k
    }

    /// Elements of the weight tensor `(cout, cin, k, k, k)`.
    pub fn weight_len(&self) -> usize {
        self.cout * self.col_rows()
    }

    /// Rejects sizes the kernels cannot handle (zero sizes, a stride of zero).
    pub fn check(&self) -> Result<()> {
        if self.k == 0 {
            bail!("conv3d: kernel size must be positive");
        }
        if self.stride == 0 {
            bail!("conv3d: stride must be positive");
        }
        if self.cin == 0 || self.cout == 0 {
            bail!("conv3d: channel counts must be positive");
        }
        Ok(())
    }
}

/// Output size of a convolution along one axis, as PyTorch computes it.
pub(crate) fn conv_out_len(input: usize, k: usize, stride: usize, padding: usize) -> Result<usize> {
    let padded = input + 2 * padding;
    if stride == 0 {
        bail!("conv3d: stride must be positive");
    }
    if padded < k {
        bail!("conv3d: kernel size {k} is larger than the padded input size {padded}");
    }
    Ok((padded - k) / stride + 1)
}

/// Output size of a transposed convolution along one axis, as PyTorch computes it.
pub(crate) fn conv_transpose_out_len(
    input: usize,
    k: usize,
    stride: usize,
    padding: usize,
    output_padding: usize,
) -> Result<usize> {
    if stride == 0 {
        bail!("conv_transpose3d: stride must be positive");
    }
    if output_padding >= stride {
        bail!("conv_transpose3d: output padding {output_padding} must be smaller than the stride {stride}");
    }
    if input == 0 {
        bail!("conv_transpose3d: input size must be positive");
    }
    let full = (input - 1) * stride + k + output_padding;
    if full <= 2 * padding {
        bail!("conv_transpose3d: padding {padding} leaves no output for input size {input}");
    }
    Ok(full - 2 * padding)
}
