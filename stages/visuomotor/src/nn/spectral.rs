//! Spectral normalization (Miyato et al., 2018): a weight divided by an estimate of its largest
//! singular value, kept by one power iteration per training step (`sngan` and `sagan` in
//! `specs/visuomotor.md`).
//!
//! A weight of any shape (out, …) is seen as the matrix W (out, rest). The estimate keeps a unit
//! vector u (out); a step computes `v = normalize(Wᵀu)`, `u = normalize(Wv)` without gradients,
//! then `σ = uᵀ W v` with gradients through W, and returns `W / σ`. After enough steps σ is the
//! largest singular value and the normalized weight's is 1.

use candle_core::{Result, Tensor};

/// The power-iteration state of one spectrally normalized weight.
#[derive(Clone, Debug)]
pub struct SpectralNorm {
    /// The left singular vector estimate, (out): a buffer, saved with checkpoints.
    pub u: Tensor,
    pub eps: f64,
}

impl SpectralNorm {
    /// Starts from `u0` (out), e.g. a seeded normal draw; it is normalized here.
    pub fn new(u0: &Tensor) -> Result<Self> {
        let eps = 1e-12;
        Ok(Self { u: normalize(u0, eps)?, eps })
    }

    /// One power iteration on `w` (updating u), then `w / σ`. In evaluation, use
    /// [`Self::apply`], which leaves u as it is.
    pub fn step(&mut self, w: &Tensor) -> Result<Tensor> {
        let m = w.flatten_from(1)?.detach();
        let v = normalize(&m.t()?.matmul(&self.u.unsqueeze(1)?)?.squeeze(1)?, self.eps)?;
        self.u = normalize(&m.matmul(&v.unsqueeze(1)?)?.squeeze(1)?, self.eps)?;
        self.divide(w, &v)
    }

    /// `w / σ` with the current u (and v = normalize(Wᵀu)), without updating the estimate.
    pub fn apply(&self, w: &Tensor) -> Result<Tensor> {
        let m = w.flatten_from(1)?.detach();
        let v = normalize(&m.t()?.matmul(&self.u.unsqueeze(1)?)?.squeeze(1)?, self.eps)?;
        self.divide(w, &v)
    }

    /// The current estimate σ = uᵀ W v of `w`'s largest singular value (no gradient).
    pub fn sigma(&self, w: &Tensor) -> Result<f64> {
        let m = w.flatten_from(1)?.detach();
        let v = normalize(&m.t()?.matmul(&self.u.unsqueeze(1)?)?.squeeze(1)?, self.eps)?;
        sigma(&m, &self.u, &v)?.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()
    }

    fn divide(&self, w: &Tensor, v: &Tensor) -> Result<Tensor> {
        let s = sigma(&w.flatten_from(1)?, &self.u, v)?;
        w.broadcast_div(&s)
    }
}

/// `uᵀ M v` as a scalar tensor (gradients flow through `m` only if it carries them).
fn sigma(m: &Tensor, u: &Tensor, v: &Tensor) -> Result<Tensor> {
    u.unsqueeze(0)?.matmul(&m.matmul(&v.unsqueeze(1)?)?)?.squeeze(1)?.squeeze(0)
}

fn normalize(x: &Tensor, eps: f64) -> Result<Tensor> {
    let norm = (x.sqr()?.sum_all()?.sqrt()? + eps)?;
    x.broadcast_div(&norm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    use crate::testing::normal_f64 as values;

    /// The singular values of `w` seen as (out, rest), by nalgebra's SVD: the oracle.
    fn singular_values(w: &Tensor) -> Vec<f64> {
        let m = w.flatten_from(1).unwrap();
        let (r, c) = m.dims2().unwrap();
        let data = m.flatten_all().unwrap().to_vec1::<f64>().unwrap();
        let mut s: Vec<f64> = DMatrix::from_row_slice(r, c, &data)
            .svd(false, false)
            .singular_values
            .iter()
            .copied()
            .collect();
        s.sort_by(|a, b| b.total_cmp(a));
        s
    }

    #[test]
    fn power_iteration_converges_to_the_largest_singular_value() {
        // A conv weight (out 6, in 4, 3×3): the matrix is 6 × 36.
        let w = values(&[6, 4, 3, 3], 1);
        let s = singular_values(&w);
        let mut sn = SpectralNorm::new(&values(&[6], 2)).unwrap();
        let first = sn.sigma(&w).unwrap();
        assert!(first < s[0], "the first estimate {first} is below σ₁ {}", s[0]);
        for _ in 0..200 {
            sn.step(&w).unwrap();
        }
        let est = sn.sigma(&w).unwrap();
        assert!((est - s[0]).abs() < 1e-9 * s[0], "{est} vs SVD {}", s[0]);
        // The normalized weight's largest singular value is 1, the rest scale with it.
        let normed = singular_values(&sn.apply(&w).unwrap());
        assert!((normed[0] - 1.0).abs() < 1e-9, "{normed:?}");
        assert!((normed[1] - s[1] / s[0]).abs() < 1e-9);
    }

    #[test]
    fn one_step_per_call_tracks_a_slowly_changing_weight() {
        // As in training: the weight moves a little between steps, one iteration each.
        let mut sn = SpectralNorm::new(&values(&[5], 3)).unwrap();
        let base = values(&[5, 8], 4);
        let drift = (values(&[5, 8], 5) * 1e-3).unwrap();
        let mut w = base.clone();
        for _ in 0..100 {
            w = (w + &drift).unwrap();
            sn.step(&w).unwrap();
        }
        let s = singular_values(&w)[0];
        assert!((sn.sigma(&w).unwrap() - s).abs() < 1e-4 * s);
    }

    #[test]
    fn gradients_through_the_normalized_weight_match_finite_differences() {
        // u fixed (apply), so the function of W is W / (uᵀ W v(W)) with v = normalize(Wᵀu)
        // held constant by the detach: the gradient is the one of W / (uᵀ W v) at fixed v.
        let sn = SpectralNorm::new(&values(&[4], 6)).unwrap();
        let x = values(&[6, 3], 7);
        let v_fixed = {
            let w = values(&[4, 6], 8);
            normalize(
                &w.t().unwrap().matmul(&sn.u.unsqueeze(1).unwrap()).unwrap().squeeze(1).unwrap(),
                1e-12,
            )
            .unwrap()
        };
        let f = |t: &[Tensor]| {
            let normed = t[0].broadcast_div(&sigma(&t[0], &sn.u, &v_fixed).unwrap()).unwrap();
            normed.matmul(&x).unwrap().sqr().unwrap().sum_all().unwrap()
        };
        train::gradcheck::check_gradients(&[values(&[4, 6], 8)], &f, 24, 1e-6);
        // And step() divides by u'ᵀ W v, v from the old u and u' from v (PyTorch's order).
        let mut stepped = sn.clone();
        let w = values(&[4, 6], 8);
        let out = stepped.step(&w).unwrap();
        let s = sigma(&w, &stepped.u, &v_fixed).unwrap().to_scalar::<f64>().unwrap();
        let diff = (out - (w / s).unwrap()).unwrap().abs().unwrap().max_all().unwrap();
        assert!(diff.to_scalar::<f64>().unwrap() < 1e-12);
    }
}
