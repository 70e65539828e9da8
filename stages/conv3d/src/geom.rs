//! The geometry of one 3-D convolution, shared by the forward op and both of its adjoints.
//!
//! A convolution maps a "big" volume (the conv's input, `cin` channels) to a "small" volume
//! (its output, `cout` channels). The transposed convolution is the adjoint map from small to big
//! with the same geometry, which is why one [`Geometry`] describes both: for `conv3d` the big side
//! is the input, for `conv_transpose3d` it is the output.
//!
//! Along every axis `a`, small-side voxel `o` and tap `t` read big-side voxel
//! `o·stride[a] − padding[a] + t·dilation[a]` (zero outside the big side). Nothing requires the
//! small side to be the exact output size of the big one: the map is defined for any sizes.

use candle_core::{bail, Result};

/// Sizes of one convolution with per-axis kernel, stride, padding and dilation (no groups).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) struct Geometry {
    /// Channels of the big side (the conv's input).
    pub cin: usize,
    /// Channels of the small side (the conv's output).
    pub cout: usize,
    /// Spatial size (D, H, W) of the big side.
    pub big: [usize; 3],
    /// Spatial size (D, H, W) of the small side.
    pub small: [usize; 3],
    /// Kernel size along D, H, W.
    pub k: [usize; 3],
    /// Stride along D, H, W.
    pub stride: [usize; 3],
    /// Zero padding at both ends of each axis of the big side.
    pub padding: [usize; 3],
    /// Spacing of the taps along D, H, W (1: adjacent).
    pub dilation: [usize; 3],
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

    /// Taps of the kernel: `kd · kh · kw`.
    pub fn taps(&self) -> usize {
        self.k.iter().product()
    }

    /// Rows of the vol2col matrix: `cin · kd · kh · kw`.
    pub fn col_rows(&self) -> usize {
        self.cin * self.taps()
    }

    /// Elements of the weight tensor `(cout, cin, kd, kh, kw)`.
    pub fn weight_len(&self) -> usize {
        self.cout * self.col_rows()
    }

    /// Rejects sizes the kernels cannot handle (zero sizes, a stride or dilation of zero).
    pub fn check(&self) -> Result<()> {
        if self.k.contains(&0) {
            bail!("conv3d: kernel sizes must be positive, got {:?}", self.k);
        }
        if self.stride.contains(&0) {
            bail!("conv3d: strides must be positive, got {:?}", self.stride);
        }
        if self.dilation.contains(&0) {
            bail!("conv3d: dilations must be positive, got {:?}", self.dilation);
        }
        if self.cin == 0 || self.cout == 0 {
            bail!("conv3d: channel counts must be positive");
        }
        Ok(())
    }
}

/// Output size of a convolution along one axis, as PyTorch computes it.
pub(crate) fn conv_out_len(
    input: usize,
    k: usize,
    stride: usize,
    padding: usize,
    dilation: usize,
) -> Result<usize> {
    if stride == 0 {
        bail!("conv3d: stride must be positive");
    }
    if k == 0 || dilation == 0 {
        bail!("conv3d: kernel size and dilation must be positive");
    }
    let padded = input + 2 * padding;
    let reach = dilation * (k - 1) + 1;
    if padded < reach {
        bail!(
            "conv3d: kernel size {k} (dilation {dilation}, reach {reach}) is larger than the padded input size {padded}"
        );
    }
    Ok((padded - reach) / stride + 1)
}

/// Output size of a transposed convolution along one axis, as PyTorch computes it.
pub(crate) fn conv_transpose_out_len(
    input: usize,
    k: usize,
    stride: usize,
    padding: usize,
    output_padding: usize,
    dilation: usize,
) -> Result<usize> {
    if stride == 0 {
        bail!("conv_transpose3d: stride must be positive");
    }
    if k == 0 || dilation == 0 {
        bail!("conv_transpose3d: kernel size and dilation must be positive");
    }
    if output_padding >= stride && output_padding >= dilation {
        bail!(
            "conv_transpose3d: output padding {output_padding} must be smaller than the stride {stride} or the dilation {dilation}"
        );
    }
    if input == 0 {
        bail!("conv_transpose3d: input size must be positive");
    }
    let full = (input - 1) * stride + dilation * (k - 1) + 1 + output_padding;
    if full <= 2 * padding {
        bail!("conv_transpose3d: padding {padding} leaves no output for input size {input}");
    }
    Ok(full - 2 * padding)
}
