//! PSNR and SSIM of 8-bit images, as scikit-image computes them (`specs/video.md`,
//! "Evaluation"): images in [0, 1] (`u8 / 255`), `peak_signal_noise_ratio(data_range=1)` and
//! `structural_similarity(gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
//! data_range=1, channel_axis=-1)`.
//!
//! SSIM per channel: local means, variances and covariance under an 11×11 Gaussian window
//! (σ 1.5, truncated at 3.5σ, weights normalized to sum 1, as `scipy.ndimage.gaussian_filter`
//! builds them), `S = (2·μx·μy + C1)(2·σxy + C2) / ((μx² + μy² + C1)(σx² + σy² + C2))` with
//! `C1 = 0.01²`, `C2 = 0.03²`, averaged over the pixels at least 5 from every border (the
//! window then lies inside the image, so the filter's border mode plays no part), then over the
//! channels. Only those interior pixels are filtered: a horizontal pass over every row for the
//! interior columns and a vertical pass for the interior rows, in f64, with loops the compiler
//! vectorizes.
//!
//! A [−1, 1] convention would give a PSNR 6.02 dB lower (the data range doubles); these are on
//! [0, 1].

/// σ of the Gaussian window.
pub const SIGMA: f64 = 1.5;
/// The window's radius: `int(3.5·σ + 0.5)` (scikit-image's truncate 3.5).
pub const RADIUS: usize = 5;
/// The window's side.
pub const WINDOW: usize = 2 * RADIUS + 1;
const C1: f64 = 0.01 * 0.01;
const C2: f64 = 0.03 * 0.03;

/// PSNR (dB) of `test` against `truth` on [0, 1]: `10·log10(1 / MSE)`; `+∞` when they are equal.
///
/// # Panics
/// When the lengths differ or are zero (a bug in the caller).
pub fn psnr(truth: &[u8], test: &[u8]) -> f64 {
    assert!(!truth.is_empty() && truth.len() == test.len(), "psnr: image sizes differ");
    let sse: u64 = truth
        .iter()
        .zip(test)
        .map(|(&a, &b)| {
            let d = a as i64 - b as i64;
            (d * d) as u64
        })
        .sum();
    let mse = sse as f64 / (255.0 * 255.0) / truth.len() as f64;
    10.0 * (1.0 / mse).log10()
}

/// The normalized 1-D Gaussian weights of the window.
fn weights() -> [f64; WINDOW] {
    let mut w = [0.0; WINDOW];
    let s2 = SIGMA * SIGMA;
    for (i, v) in w.iter_mut().enumerate() {
        let x = i as f64 - RADIUS as f64;
        *v = (-0.5 / s2 * x * x).exp();
    }
    let total: f64 = w.iter().sum();
    w.map(|v| v / total)
}

/// Reusable buffers for [`Ssim::ssim`], so that evaluating many pairs allocates once.
#[derive(Clone, Debug)]
pub struct Ssim {
    w: [f64; WINDOW],
    /// The five maps x, y, x², y², xy of one channel (planar, `h·w` each).
    maps: Vec<f64>,
    /// Their horizontal passes (`h × (w − 2r)` each).
    hpass: Vec<f64>,
    /// One row of the vertical pass per map.
    row: Vec<f64>,
}

impl Default for Ssim {
    fn default() -> Self {
        Self { w: weights(), maps: Vec::new(), hpass: Vec::new(), row: Vec::new() }
    }
}

/// Why two images cannot be compared.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum MetricError {
    #[error("images of {0} and {1} bytes do not both hold {2}×{3}×{4}")]
    Size(usize, usize, usize, usize, usize),
    #[error("an image of {0}×{1} is smaller than the {WINDOW}×{WINDOW} SSIM window")]
    TooSmall(usize, usize),
}

impl Ssim {
    /// Mean SSIM of two `h × w × channels` images (row-major HWC, 8 bits).
    pub fn ssim(
        &mut self,
        a: &[u8],
        b: &[u8],
        h: usize,
        w: usize,
        channels: usize,
    ) -> Result<f64, MetricError> {
        if a.len() != h * w * channels || b.len() != a.len() || channels == 0 {
            return Err(MetricError::Size(a.len(), b.len(), h, w, channels));
        }
        if h < WINDOW || w < WINDOW {
            return Err(MetricError::TooSmall(h, w));
        }
        let mut total = 0.0;
        for c in 0..channels {
            total += self.channel(a, b, h, w, channels, c);
        }
        Ok(total / channels as f64)
    }

    /// Mean SSIM of channel `c`.
    fn channel(&mut self, a: &[u8], b: &[u8], h: usize, w: usize, nc: usize, c: usize) -> f64 {
        let n = h * w;
        let (ow, oh) = (w - 2 * RADIUS, h - 2 * RADIUS);
        self.maps.resize(5 * n, 0.0);
        let (mx, rest) = self.maps.split_at_mut(n);
        let (my, rest) = rest.split_at_mut(n);
        let (mxx, rest) = rest.split_at_mut(n);
        let (myy, mxy) = rest.split_at_mut(n);
        for i in 0..n {
            let x = a[i * nc + c] as f64 / 255.0;
            let y = b[i * nc + c] as f64 / 255.0;
            mx[i] = x;
            my[i] = y;
            mxx[i] = x * x;
            myy[i] = y * y;
            mxy[i] = x * y;
        }
        // Horizontal pass: every row, interior columns.
        self.hpass.clear();
        self.hpass.resize(5 * h * ow, 0.0);
        let wt = self.w;
        for (m, hp) in self.maps.chunks_exact(n).zip(self.hpass.chunks_exact_mut(h * ow)) {
            for (src, dst) in m.chunks_exact(w).zip(hp.chunks_exact_mut(ow)) {
                for (k, &wk) in wt.iter().enumerate() {
                    for (d, &s) in dst.iter_mut().zip(&src[k..k + ow]) {
                        *d += wk * s;
                    }
                }
            }
        }
        // Vertical pass, one interior row at a time, then the SSIM map of that row.
        self.row.clear();
        self.row.resize(5 * ow, 0.0);
        let mut sum = 0.0;
        for i in 0..oh {
            self.row.iter_mut().for_each(|v| *v = 0.0);
            for (hp, out) in self.hpass.chunks_exact(h * ow).zip(self.row.chunks_exact_mut(ow)) {
                for (k, &wk) in wt.iter().enumerate() {
                    let src = &hp[(i + k) * ow..(i + k + 1) * ow];
                    for (d, &s) in out.iter_mut().zip(src) {
                        *d += wk * s;
                    }
                }
            }
            let (ux, rest) = self.row.split_at(ow);
            let (uy, rest) = rest.split_at(ow);
            let (uxx, rest) = rest.split_at(ow);
            let (uyy, uxy) = rest.split_at(ow);
            for j in 0..ow {
                let vx = uxx[j] - ux[j] * ux[j];
                let vy = uyy[j] - uy[j] * uy[j];
                let vxy = uxy[j] - ux[j] * uy[j];
                let a1 = 2.0 * ux[j] * uy[j] + C1;
                let a2 = 2.0 * vxy + C2;
                let b1 = ux[j] * ux[j] + uy[j] * uy[j] + C1;
                let b2 = vx + vy + C2;
                sum += (a1 * a2) / (b1 * b2);
            }
        }
        sum / (oh * ow) as f64
    }
}

/// Mean SSIM of two `h × w × channels` images (see [`Ssim`] to reuse buffers).
pub fn ssim(a: &[u8], b: &[u8], h: usize, w: usize, channels: usize) -> Result<f64, MetricError> {
    Ssim::default().ssim(a, b, h, w, channels)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_images_have_ssim_one_and_infinite_psnr() {
        let img: Vec<u8> = (0..16 * 16 * 3).map(|i| (i * 37 % 256) as u8).collect();
        assert!((ssim(&img, &img, 16, 16, 3).unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(psnr(&img, &img), f64::INFINITY);
    }

    #[test]
    fn psnr_of_a_constant_error_is_analytic() {
        // Every byte off by 5 levels: MSE = (5/255)², PSNR = 20·log10(255/5).
        let a = vec![100u8; 64 * 64 * 3];
        let b = vec![105u8; 64 * 64 * 3];
        assert!((psnr(&a, &b) - 20.0 * (255.0f64 / 5.0).log10()).abs() < 1e-12);
    }

    #[test]
    fn weights_sum_to_one_and_are_symmetric() {
        let w = weights();
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        for k in 0..RADIUS {
            assert_eq!(w[k], w[WINDOW - 1 - k]);
        }
    }

    #[test]
    fn bad_sizes_are_errors() {
        let a = vec![0u8; 10 * 10];
        assert_eq!(ssim(&a, &a, 10, 10, 1), Err(MetricError::TooSmall(10, 10)));
        assert!(ssim(&a, &a[1..], 10, 10, 1).is_err());
    }
}
