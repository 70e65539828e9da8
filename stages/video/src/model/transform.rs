//! The pixel-motion transforms of Finn et al. (2016) that the video generators end in.
//!
//! - [`dna`]: every output pixel is the expectation of the k×k neighbourhood of the same pixel
//!   in the input frame under per-pixel weights (the seed's equation 4): the generator predicts
//!   k² weight maps and a softmax over them makes each pixel's weights a distribution.
//! - [`cdna`]: K kernels per image, each applied to the whole frame (a correlation, PyTorch's
//!   convention), giving K transformed frames that masks then composite.
//!
//! Both keep the frame size: the frame is padded by edge replication, (k − 1)/2 pixels before
//! and the rest after along each axis, so that an even k (the authors' code used 6 and 10) has
//! its extra tap after the centre. Edge replication rather than zeros: a pixel that comes from
//! outside the table is the table's border, not a grey band. Both are compositions of candle
//! ops (narrow, broadcast multiply, the `conv3d` crate's 2-D convolution), so autograd gives
//! their gradients in the frame and in the weights or kernels. [`dna_softmax`] is the DNA
//! transform fused with the bias and the softmax that make its weights, one CPU op forward and
//! backward, for the generators' hot path.

use candle_core::{bail, Result, Tensor, D};

mod blend_op;
mod dna_op;
mod rows;

pub use blend_op::{mask_blend, mask_blend_composite};
pub use dna_op::{
    dna_softmax, dna_softmax_composite, dna_softmax_steps, dna_softmax_steps_composite,
};

/// Padding before and after along an axis for a k-tap "same" window.
pub fn same_padding(k: usize) -> (usize, usize) {
    let lo = (k - 1) / 2;
    (lo, k - 1 - lo)
}

/// `frame` (N, C, H, W) padded by edge replication for a k×k window.
fn pad_same(frame: &Tensor, kh: usize, kw: usize) -> Result<Tensor> {
    let (th, bh) = same_padding(kh);
    let (lw, rw) = same_padding(kw);
    frame.pad_with_same(2, th, bh)?.pad_with_same(3, lw, rw)
}

/// Dynamic neural advection: `frame` (N, C, H, W) and per-pixel `weights` (N, k², H, W), tap
/// `i·k + j` the pixel `i − lo` rows and `j − lo` columns away (`lo` = (k − 1)/2); returns
/// (N, C, H, W) with `out[n, c, y, x] = Σ_ij weights[n, ik + j, y, x] · frame[n, c, y + i − lo,
/// x + j − lo]` (edge-replicated outside). The weights are used as given: normalize them first
/// (a softmax over the taps) for an expectation.
pub fn dna(frame: &Tensor, weights: &Tensor, k: usize) -> Result<Tensor> {
    let (n, c, h, w) = frame.dims4()?;
    let (wn, taps, wh, ww) = weights.dims4()?;
    if (wn, taps, wh, ww) != (n, k * k, h, w) {
        bail!(
            "dna: weights of shape {:?} do not fit a frame {:?} and k = {k} (want {:?})",
            weights.dims(),
            frame.dims(),
            (n, k * k, h, w)
        );
    }
    // The k² shifted frames stacked on a tap axis, (N, k², C, H, W), weighted by the taps'
    // maps broadcast over the channels and summed over the taps: three ops whose backward
    // passes are as cheap as their forward ones. (Narrowing the weights per tap instead makes
    // the backward pass quadratic in k²: each narrow's gradient is a zero-padded copy of the
    // whole weight tensor.)
    let padded = pad_same(frame, k, k)?;
    let mut shifted = Vec::with_capacity(k * k);
    for i in 0..k {
        let rows = padded.narrow(2, i, h)?;
        for j in 0..k {
            shifted.push(rows.narrow(3, j, w)?);
        }
    }
    let stack = Tensor::stack(&shifted, 1)?;
    let taps = weights.reshape((n, k * k, 1, h, w))?;
    stack.broadcast_mul(&taps)?.sum(1)?.reshape((n, c, h, w))
}

/// Convolutional DNA: `frame` (N, C, H, W) and `kernels` (N, K, kh, kw), one set of K kernels
/// per image; returns (N, K, C, H, W) with `out[n, q, c, y, x] = Σ_ij kernels[n, q, i, j] ·
/// frame[n, c, y + i − lo_h, x + j − lo_w]` (edge-replicated outside). The kernels are used as
/// given: normalize them first ([`normalize_kernels`]). A transposed view of [`cdna_by_channel`].
pub fn cdna(frame: &Tensor, kernels: &Tensor) -> Result<Tensor> {
    cdna_by_channel(frame, kernels)?.transpose(1, 2)
}

/// [`cdna`] with the channels first: (N, C, K, H, W), the layout in which one convolution per
/// image gives them (so that nothing is transposed).
pub fn cdna_by_channel(frame: &Tensor, kernels: &Tensor) -> Result<Tensor> {
    let (n, c, h, w) = frame.dims4()?;
    let (kn, q, kh, kw) = kernels.dims4()?;
    if kn != n {
        bail!("cdna: {kn} kernel sets for {n} frames");
    }
    let padded = pad_same(frame, kh, kw)?;
    let mut per_image = Vec::with_capacity(n);
    for i in 0..n {
        // The C channels of image i as a batch of one-channel images, its K kernels as K
        // output channels: (C, 1, H', W') ⊛ (K, 1, kh, kw) → (C, K, H, W).
        let x = padded.narrow(0, i, 1)?.reshape((c, 1, h + kh - 1, w + kw - 1))?;
        let k = kernels.narrow(0, i, 1)?.reshape((q, 1, kh, kw))?;
        per_image.push(conv3d::conv2d(&x, &k, &conv3d::Conv2dConfig::default())?);
    }
    Tensor::stack(&per_image, 0)
}

/// The smallest weight a normalized kernel tap keeps (Finn et al.'s `RELU_SHIFT`).
pub const RELU_SHIFT: f64 = 1e-12;

/// CDNA kernels (…, kh, kw) made non-negative and summing to one over each kernel:
/// `(relu(x − ε) + ε) / Σ (relu(x − ε) + ε)` with ε = [`RELU_SHIFT`].
pub fn normalize_kernels(kernels: &Tensor) -> Result<Tensor> {
    let shifted = ((kernels - RELU_SHIFT)?.relu()? + RELU_SHIFT)?;
    let sum = shifted.sum_keepdim(D::Minus1)?.sum_keepdim(D::Minus2)?;
    shifted.broadcast_div(&sum)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    /// A deterministic pseudo-random tensor in [−1, 1).
    fn values(shape: &[usize], salt: u64) -> Tensor {
        let n: usize = shape.iter().product();
        let v: Vec<f64> = (0..n as u64)
            .map(|i| {
                let x = (i + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt.wrapping_mul(0xD1B5);
                ((x >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
            })
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn vec4(t: &Tensor) -> Vec<f64> {
        t.flatten_all().unwrap().to_vec1::<f64>().unwrap()
    }

    /// Edge-replicated pixel read of a (N, C, H, W) buffer.
    fn at(f: &[f64], dims: [usize; 4], n: usize, c: usize, y: isize, x: isize) -> f64 {
        let [_, cc, h, w] = dims;
        let y = y.clamp(0, h as isize - 1) as usize;
        let x = x.clamp(0, w as isize - 1) as usize;
        f[((n * cc + c) * h + y) * w + x]
    }

    fn naive_dna(frame: &[f64], weights: &[f64], dims: [usize; 4], k: usize) -> Vec<f64> {
        let [n, c, h, w] = dims;
        let lo = same_padding(k).0 as isize;
        let mut out = vec![0.0; n * c * h * w];
        for b in 0..n {
            for ch in 0..c {
                for y in 0..h {
                    for x in 0..w {
                        let mut s = 0.0;
                        for i in 0..k {
                            for j in 0..k {
                                let wv = weights[((b * k * k + i * k + j) * h + y) * w + x];
                                let yy = y as isize + i as isize - lo;
                                let xx = x as isize + j as isize - lo;
                                s += wv * at(frame, dims, b, ch, yy, xx);
                            }
                        }
                        out[((b * c + ch) * h + y) * w + x] = s;
                    }
                }
            }
        }
        out
    }

    fn naive_cdna(
        frame: &[f64],
        kernels: &[f64],
        dims: [usize; 4],
        q: usize,
        kh: usize,
        kw: usize,
    ) -> Vec<f64> {
        let [n, c, h, w] = dims;
        let (lh, lw) = (same_padding(kh).0 as isize, same_padding(kw).0 as isize);
        let mut out = vec![0.0; n * q * c * h * w];
        for b in 0..n {
            for p in 0..q {
                for ch in 0..c {
                    for y in 0..h {
                        for x in 0..w {
                            let mut s = 0.0;
                            for i in 0..kh {
                                for j in 0..kw {
                                    let kv = kernels[((b * q + p) * kh + i) * kw + j];
                                    let yy = y as isize + i as isize - lh;
                                    let xx = x as isize + j as isize - lw;
                                    s += kv * at(frame, dims, b, ch, yy, xx);
                                }
                            }
                            out[(((b * q + p) * c + ch) * h + y) * w + x] = s;
                        }
                    }
                }
            }
        }
        out
    }

    fn close(a: &[f64], b: &[f64], tol: f64) {
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= tol * (1.0 + y.abs()), "element {i}: {x} vs {y}");
        }
    }

    #[test]
    fn dna_matches_a_naive_loop_for_odd_and_even_windows() {
        for (k, dims) in [(5, [2, 3, 7, 6]), (6, [1, 2, 5, 8]), (1, [1, 1, 3, 3])] {
            let [n, c, h, w] = dims;
            let frame = values(&[n, c, h, w], 1);
            let weights = values(&[n, k * k, h, w], 2);
            let got = vec4(&dna(&frame, &weights, k).unwrap());
            close(&got, &naive_dna(&vec4(&frame), &vec4(&weights), dims, k), 1e-12);
        }
    }

    #[test]
    fn dna_with_a_one_hot_tap_shifts_the_frame() {
        // All weight on the tap one row down and two columns left: out(y, x) = in(y+1, x−2),
        // clamped at the border.
        let (k, dims) = (5, [1, 1, 4, 5]);
        let frame = values(&[1, 1, 4, 5], 3);
        let mut w = vec![0.0; 25 * 20];
        let tap = 3 * 5;
        w[tap * 20..(tap + 1) * 20].fill(1.0);
        let weights = Tensor::from_vec(w, (1, 25, 4, 5), &Device::Cpu).unwrap();
        let got = vec4(&dna(&frame, &weights, k).unwrap());
        let f = vec4(&frame);
        for y in 0..4 {
            for x in 0..5 {
                assert_eq!(got[y * 5 + x], at(&f, dims, 0, 0, y as isize + 1, x as isize - 2));
            }
        }
    }

    #[test]
    fn cdna_matches_a_naive_loop() {
        for (q, kh, kw, dims) in [(3, 5, 5, [2, 3, 6, 7]), (2, 4, 6, [1, 2, 5, 5])] {
            let [n, c, h, w] = dims;
            let frame = values(&[n, c, h, w], 4);
            let kernels = values(&[n, q, kh, kw], 5);
            let got = cdna(&frame, &kernels).unwrap();
            assert_eq!(got.dims(), [n, q, c, h, w]);
            close(&vec4(&got), &naive_cdna(&vec4(&frame), &vec4(&kernels), dims, q, kh, kw), 1e-12);
        }
    }

    #[test]
    fn normalized_kernels_are_distributions_that_keep_a_constant_frame() {
        let k = normalize_kernels(&values(&[2, 3, 4, 4], 6)).unwrap();
        let v = vec4(&k);
        assert!(v.iter().all(|&x| x > 0.0));
        for kernel in v.chunks(16) {
            assert!((kernel.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
        let frame = (Tensor::ones((2, 3, 5, 5), DType::F64, &Device::Cpu).unwrap() * 0.25).unwrap();
        assert!(vec4(&cdna(&frame, &k).unwrap()).iter().all(|&x| (x - 0.25).abs() < 1e-12));
    }

    fn check_gradients(inputs: &[Tensor], f: &dyn Fn(&[Tensor]) -> Tensor) {
        train::gradcheck::check_gradients(inputs, f, 7, 1e-6);
    }

    #[test]
    fn dna_gradients_match_finite_differences() {
        let probe = values(&[2, 2, 5, 6], 9);
        let f = |t: &[Tensor]| {
            let weights = candle_nn::ops::softmax(&t[1], 1).unwrap();
            (dna(&t[0], &weights, 3).unwrap() * &probe).unwrap().sum_all().unwrap()
        };
        check_gradients(&[values(&[2, 2, 5, 6], 7), values(&[2, 9, 5, 6], 8)], &f);
    }

    #[test]
    fn cdna_gradients_match_finite_differences() {
        let probe = values(&[2, 3, 2, 5, 6], 12);
        let f = |t: &[Tensor]| {
            let k = normalize_kernels(&t[1]).unwrap();
            (cdna(&t[0], &k).unwrap() * &probe).unwrap().sum_all().unwrap()
        };
        // Kernel values away from the ReLU's kink at ε.
        let kernels = (values(&[2, 3, 4, 3], 11).abs().unwrap() + 0.1).unwrap();
        check_gradients(&[values(&[2, 2, 5, 6], 10), kernels], &f);
    }
}
