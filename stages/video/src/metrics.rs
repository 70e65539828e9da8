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
//! interior columns and a vertical pass for the interior rows, in f64, streamed row by row
//! through a ring of the last 11 horizontal passes (all of it stays in the L1 cache), the
//! window's symmetric taps paired, with loops the compiler vectorizes (AVX2 + FMA where the CPU
//! has them, with the same bits as without).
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
    /// One image row of the five maps x, y, x², y², xy (`5 × w`).
    maps: Vec<f64>,
    /// The horizontal passes of the last [`WINDOW`] rows, a ring indexed by `row % WINDOW`;
    /// each slot holds the five maps' interior columns (`5 × (w − 2r)`).
    ring: Vec<f64>,
    /// The vertical pass of the five maps for one interior row, then its SSIM map.
    row: Vec<f64>,
}

impl Default for Ssim {
    fn default() -> Self {
        Self { w: weights(), maps: Vec::new(), ring: Vec::new(), row: Vec::new() }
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

/// One channel's pixels and geometry.
#[derive(Clone, Copy)]
struct Channel<'a> {
    a: &'a [u8],
    b: &'a [u8],
    h: usize,
    w: usize,
    channels: usize,
    c: usize,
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
            total += self.channel(Channel { a, b, h, w, channels, c });
        }
        Ok(total / channels as f64)
    }

    /// Mean SSIM of one channel, with AVX2 + FMA where the CPU has them. Both builds of the
    /// same code give the same bits: every multiply-add is an explicit `mul_add` (one rounding,
    /// whether the CPU fuses it or the library computes it), and nothing else is reordered.
    fn channel(&mut self, ch: Channel) -> f64 {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has the features `channel_fma` is compiled for (detected above).
            return unsafe { self.channel_fma(ch) };
        }
        self.channel_body(ch)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn channel_fma(&mut self, ch: Channel) -> f64 {
        self.channel_body(ch)
    }

    /// The filter streams over the rows: each row's five maps are built and filtered
    /// horizontally into the ring; once [`WINDOW`] rows are in, the vertical pass gives one
    /// interior row of local statistics and its SSIM values, summed in row-major order.
    #[inline(always)]
    fn channel_body(&mut self, ch: Channel) -> f64 {
        let Channel { a, b, h, w, channels: nc, c } = ch;
        let ow = w - 2 * RADIUS;
        let wt = self.w;
        self.maps.resize(5 * w, 0.0);
        self.ring.resize(WINDOW * 5 * ow, 0.0);
        self.row.resize(6 * ow, 0.0);
        let mut sum = 0.0;
        for r in 0..h {
            let (mx, rest) = self.maps.split_at_mut(w);
            let (my, rest) = rest.split_at_mut(w);
            let (mxx, rest) = rest.split_at_mut(w);
            let (myy, mxy) = rest.split_at_mut(w);
            let (ra, rb) = (&a[r * w * nc..(r + 1) * w * nc], &b[r * w * nc..(r + 1) * w * nc]);
            for q in 0..w {
                let x = ra[q * nc + c] as f64 / 255.0;
                let y = rb[q * nc + c] as f64 / 255.0;
                mx[q] = x;
                my[q] = y;
                mxx[q] = x * x;
                myy[q] = y * y;
                mxy[q] = x * y;
            }
            let slot = &mut self.ring[(r % WINDOW) * 5 * ow..(r % WINDOW + 1) * 5 * ow];
            for (src, dst) in self.maps.chunks_exact(w).zip(slot.chunks_exact_mut(ow)) {
                horizontal(&wt, src, dst);
            }
            if r + 1 < WINDOW {
                continue;
            }
            // Interior row r − 2r: the ring's slots in window order.
            let top = r + 1 - WINDOW;
            let (stats, map) = self.row.split_at_mut(5 * ow);
            for m in 0..5 {
                let out = &mut stats[m * ow..(m + 1) * ow];
                let tap = |k: usize| {
                    let s = ((top + k) % WINDOW) * 5 * ow + m * ow;
                    &self.ring[s..s + ow]
                };
                vertical(&wt, &tap, out);
            }
            let (ux, rest) = stats.split_at(ow);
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
                map[j] = (a1 * a2) / (b1 * b2);
            }
            for &v in map.iter() {
                sum += v;
            }
        }
        sum / ((h - 2 * RADIUS) * ow) as f64
    }
}

/// `dst[j] = Σ_k w[k]·src[j + k]` over the window, the symmetric taps paired
/// (`w[k]·(s[j+k] + s[j+2r−k])`), accumulated in registers across the taps.
#[inline(always)]
fn horizontal(wt: &[f64; WINDOW], src: &[f64], dst: &mut [f64]) {
    for (j, d) in dst.iter_mut().enumerate() {
        let s = &src[j..j + WINDOW];
        let mut acc = wt[RADIUS] * s[RADIUS];
        for k in 0..RADIUS {
            acc = wt[k].mul_add(s[k] + s[WINDOW - 1 - k], acc);
        }
        *d = acc;
    }
}

/// `out[j] = Σ_k w[k]·tap(k)[j]`, the symmetric taps paired as in [`horizontal`].
#[inline(always)]
fn vertical<'a>(wt: &[f64; WINDOW], tap: &impl Fn(usize) -> &'a [f64], out: &mut [f64]) {
    let mid = tap(RADIUS);
    for (o, &m) in out.iter_mut().zip(mid) {
        *o = wt[RADIUS] * m;
    }
    for (k, &wk) in wt.iter().enumerate().take(RADIUS) {
        let (lo, hi) = (tap(k), tap(WINDOW - 1 - k));
        for ((o, &l), &u) in out.iter_mut().zip(lo).zip(hi) {
            *o = wk.mul_add(l + u, *o);
        }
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

    fn noise(n: usize, seed: u64) -> Vec<u8> {
        let mut x = seed;
        (0..n)
            .map(|_| {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (x >> 56) as u8
            })
            .collect()
    }

    /// SSIM by the definition: the full 11×11 window at every interior pixel.
    fn naive(a: &[u8], b: &[u8], h: usize, w: usize, nc: usize) -> f64 {
        let wt = weights();
        let mut total = 0.0;
        for c in 0..nc {
            let mut sum = 0.0;
            for i in RADIUS..h - RADIUS {
                for j in RADIUS..w - RADIUS {
                    let mut m = [0.0; 5];
                    for (di, wi) in wt.iter().enumerate() {
                        for (dj, wj) in wt.iter().enumerate() {
                            let p = ((i + di - RADIUS) * w + j + dj - RADIUS) * nc + c;
                            let (x, y) = (a[p] as f64 / 255.0, b[p] as f64 / 255.0);
                            for (mk, v) in m.iter_mut().zip([x, y, x * x, y * y, x * y]) {
                                *mk += wi * wj * v;
                            }
                        }
                    }
                    let [ux, uy, uxx, uyy, uxy] = m;
                    let num = (2.0 * ux * uy + C1) * (2.0 * (uxy - ux * uy) + C2);
                    let den = (ux * ux + uy * uy + C1) * (uxx - ux * ux + uyy - uy * uy + C2);
                    sum += num / den;
                }
            }
            total += sum / ((h - 2 * RADIUS) * (w - 2 * RADIUS)) as f64;
        }
        total / nc as f64
    }

    #[test]
    fn streamed_filter_matches_the_full_window_on_odd_shapes() {
        for (h, w, nc, seed) in [(11, 11, 1, 1), (23, 17, 2, 2), (12, 40, 3, 3), (64, 64, 3, 4)] {
            let a = noise(h * w * nc, seed);
            // b: a blurred toward a constant, so that the pair is correlated.
            let b: Vec<u8> =
                a.iter().zip(noise(a.len(), seed + 9)).map(|(&x, n)| x / 2 + n / 4).collect();
            let (got, want) = (ssim(&a, &b, h, w, nc).unwrap(), naive(&a, &b, h, w, nc));
            assert!((got - want).abs() < 1e-12, "{h}×{w}×{nc}: {got} vs {want}");
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_build_gives_the_portable_bits() {
        if !(std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma"))
        {
            return;
        }
        let (a, b) = (noise(64 * 64 * 3, 5), noise(64 * 64 * 3, 6));
        let mut s = Ssim::default();
        for c in 0..3 {
            let ch = Channel { a: &a, b: &b, h: 64, w: 64, channels: 3, c };
            // SAFETY: the features were detected above.
            let fast = unsafe { s.channel_fma(ch) };
            assert_eq!(fast.to_bits(), s.channel_body(ch).to_bits(), "channel {c}");
        }
    }
}
