//! The motor network's output: a mixture density network (Bishop, 1994) of K isotropic
//! Gaussians over the D joints (`specs/visuomotor.md`: 32 components over 7 joints).
//!
//! A head's raw output per sample is `K` logits, `K·D` means and `K` raw scales, in that order.
//! The weights are `softmax(logits)`; each component's σ is `softplus(raw) + floor`, so that no
//! component collapses onto one training point. The loss is the negative log-likelihood of the
//! next joint vector y, averaged over the batch:
//!
//! ```text
//! log p(y) = logsumexp_k [ log π_k − D·log σ_k − ‖y − μ_k‖² / (2σ_k²) ] − (D/2)·log 2π
//! ```
//!
//! At run time the policy takes the mean of the most probable component ([`Mixture::mode`]).

use candle_core::{Result, Tensor, D};

/// The mixture of a batch: logits (N, K), means (N, K, D), scales (N, K).
#[derive(Clone, Debug)]
pub struct Mixture {
    pub logits: Tensor,
    pub means: Tensor,
    pub sigmas: Tensor,
}

/// How many raw outputs a head needs for `components` Gaussians over `dims` values.
pub fn raw_width(components: usize, dims: usize) -> usize {
    components * (dims + 2)
}

impl Mixture {
    /// The mixture from a head's raw output (N, K·(D + 2)) (see the module docs).
    pub fn from_raw(raw: &Tensor, components: usize, dims: usize, floor: f64) -> Result<Self> {
        let (n, width) = raw.dims2()?;
        if width != raw_width(components, dims) {
            candle_core::bail!(
                "a mixture of {components} Gaussians over {dims} values needs {} outputs, not {width}",
                raw_width(components, dims)
            );
        }
        let k = components;
        let logits = raw.narrow(1, 0, k)?;
        let means = raw.narrow(1, k, k * dims)?.reshape((n, k, dims))?;
        let sigmas = (softplus(&raw.narrow(1, k + k * dims, k)?)? + floor)?;
        Ok(Self { logits, means, sigmas })
    }

    /// log p(y) for each sample, (N), for targets y (N, D).
    pub fn log_likelihood(&self, y: &Tensor) -> Result<Tensor> {
        let dims = self.means.dim(2)?;
        let log_pi = candle_nn::ops::log_softmax(&self.logits, D::Minus1)?;
        let sq = self.means.broadcast_sub(&y.unsqueeze(1)?)?.sqr()?.sum(2)?;
        let var2 = (self.sigmas.sqr()? * 2.0)?;
        let log_n = ((self.sigmas.log()? * -(dims as f64))? - (sq / var2)?)?;
        let terms = (log_pi + log_n)?;
        let half_log_2pi = 0.5 * dims as f64 * (2.0 * std::f64::consts::PI).ln();
        log_sum_exp(&terms)? - half_log_2pi
    }

    /// The batch mean of −log p(y): the training loss.
    pub fn nll(&self, y: &Tensor) -> Result<Tensor> {
        self.log_likelihood(y)?.mean_all()?.neg()
    }

    /// The mean of each sample's most probable component, (N, D).
    pub fn mode(&self) -> Result<Tensor> {
        let (n, _, dims) = self.means.dims3()?;
        let best = self.logits.argmax(D::Minus1)?; // (N) u32
        let index = best.reshape((n, 1, 1))?.broadcast_as((n, 1, dims))?.contiguous()?;
        self.means.gather(&index, 1)?.squeeze(1)
    }
}

/// `ln(1 + eˣ)` without overflow: `max(x, 0) + ln(1 + e^{−|x|})`.
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?
}

/// `logsumexp` over the last axis, shifted by the (detached) maximum.
pub fn log_sum_exp(x: &Tensor) -> Result<Tensor> {
    let max = x.max_keepdim(D::Minus1)?.detach();
    (x.broadcast_sub(&max)?.exp()?.sum_keepdim(D::Minus1)?.log()? + max)?.squeeze(D::Minus1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    use crate::testing::normal_f64 as values;

    /// log p(y) by the definition: the mixture density summed in plain f64 loops.
    fn direct(raw: &[f64], y: &[f64], k: usize, d: usize, floor: f64) -> f64 {
        let logits = &raw[..k];
        let max = logits.iter().cloned().fold(f64::MIN, f64::max);
        let z: f64 = logits.iter().map(|l| (l - max).exp()).sum();
        let mut p = 0.0;
        for c in 0..k {
            let pi = (logits[c] - max).exp() / z;
            let sigma = (1.0 + raw[k + k * d + c].exp()).ln() + floor;
            let mut density = 1.0;
            for j in 0..d {
                let diff = y[j] - raw[k + c * d + j];
                density *= (-diff * diff / (2.0 * sigma * sigma)).exp()
                    / (sigma * (2.0 * std::f64::consts::PI).sqrt());
            }
            p += pi * density;
        }
        p.ln()
    }

    #[test]
    fn log_likelihood_matches_the_density_summed_directly() {
        let (n, k, d, floor) = (4, 5, 3, 0.05);
        let raw = (values(&[n, raw_width(k, d)], 1) * 0.7).unwrap();
        let y = (values(&[n, d], 2) * 0.5).unwrap();
        let got = Mixture::from_raw(&raw, k, d, floor).unwrap().log_likelihood(&y).unwrap();
        let got = got.to_vec1::<f64>().unwrap();
        for (i, g) in got.iter().enumerate() {
            let r = raw.get(i).unwrap().to_vec1::<f64>().unwrap();
            let want = direct(&r, &y.get(i).unwrap().to_vec1::<f64>().unwrap(), k, d, floor);
            assert!((g - want).abs() < 1e-10, "sample {i}: {g} vs {want}");
        }
    }

    #[test]
    fn far_targets_stay_finite_where_the_density_underflows() {
        // Every component 40σ away: the density is 0 in f64 but the log is finite.
        let (k, d) = (2, 7);
        let raw = Tensor::zeros((1, raw_width(k, d)), DType::F64, &Device::Cpu).unwrap();
        let y = (Tensor::ones((1, d), DType::F64, &Device::Cpu).unwrap() * 30.0).unwrap();
        let mix = Mixture::from_raw(&raw, k, d, 0.0).unwrap();
        let ll = mix.log_likelihood(&y).unwrap().to_vec1::<f64>().unwrap()[0];
        let sigma = 2f64.ln();
        let want = -(d as f64) * sigma.ln()
            - 7.0 * 900.0 / (2.0 * sigma * sigma)
            - 3.5 * (2.0 * std::f64::consts::PI).ln();
        assert!((ll - want).abs() < 1e-9 * want.abs(), "{ll} vs {want}");
        let softplus_big = softplus(&Tensor::new(&[800.0f64, -800.0], &Device::Cpu).unwrap());
        assert_eq!(softplus_big.unwrap().to_vec1::<f64>().unwrap(), [800.0, 0.0]);
    }

    #[test]
    fn nll_gradients_match_finite_differences() {
        let (n, k, d) = (3, 4, 2);
        let y = (values(&[n, d], 4) * 0.5).unwrap();
        let f = |t: &[Tensor]| Mixture::from_raw(&t[0], k, d, 0.05).unwrap().nll(&y).unwrap();
        let raw = (values(&[n, raw_width(k, d)], 3) * 0.7).unwrap();
        train::gradcheck::check_gradients(&[raw], &f, 24, 1e-6);
    }

    #[test]
    fn the_mode_is_the_mean_of_the_heaviest_component() {
        let (k, d) = (3, 2);
        // Sample 0 favours component 2, sample 1 component 0.
        let raw = Tensor::new(
            &[
                [0.1f64, 0.2, 3.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.0, 0.0, 0.0],
                [4.0, 0.2, 3.0, -1.0, -2.0, 3.0, 4.0, 5.0, 6.0, 0.0, 0.0, 0.0],
            ],
            &Device::Cpu,
        )
        .unwrap();
        let mode = Mixture::from_raw(&raw, k, d, 0.0).unwrap().mode().unwrap();
        assert_eq!(mode.to_vec2::<f64>().unwrap(), [[5.0, 6.0], [-1.0, -2.0]]);
        assert!(Mixture::from_raw(&raw, 4, d, 0.0).is_err());
    }
}
