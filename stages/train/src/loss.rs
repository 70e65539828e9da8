//! Numerically stable binary cross-entropy on logits (candle-nn's is sigmoid-then-log, which
//! overflows for confident logits): BCE(l, y) = max(l, 0) − l·y + log(1 + exp(−|l|)).

use candle_core::{Result, Tensor};

/// The mean over the batch of BCE(logits, target) with one target for every element.
pub fn bce_with_logits(logits: &Tensor, target: f64) -> Result<Tensor> {
    bce_terms(logits, target)?.mean_all()
}

/// BCE(logits, target) per element.
pub fn bce_terms(logits: &Tensor, target: f64) -> Result<Tensor> {
    let softplus = logits.abs()?.neg()?.exp()?.affine(1.0, 1.0)?.log()?;
    logits.relu()? - (logits * target)? + softplus
}

/// −(1/m) Σ wᵢ log σ(lᵢ): the generator loss weighted per sample (the paper's equation 10).
pub fn weighted_neg_log_sigmoid(logits: &Tensor, weights: &Tensor) -> Result<Tensor> {
    bce_terms(logits, 1.0)?.mul(weights)?.mean_all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn matches_the_naive_formula_and_stays_finite() {
        let l = [-3.0f32, -0.5, 0.0, 0.7, 4.0];
        let t = Tensor::new(&l, &Device::Cpu).unwrap();
        let got = bce_terms(&t, 0.8).unwrap().to_vec1::<f32>().unwrap();
        for (g, &x) in got.iter().zip(&l) {
            let p = 1.0 / (1.0 + (-x as f64).exp());
            let want = -(0.8 * p.ln() + 0.2 * (1.0 - p).ln());
            assert!((*g as f64 - want).abs() < 1e-5, "{g} vs {want}");
        }
        let big = Tensor::new(&[-200.0f32, 200.0], &Device::Cpu).unwrap();
        let v = bce_terms(&big, 1.0).unwrap().to_vec1::<f32>().unwrap();
        assert!((v[0] - 200.0).abs() < 1e-3 && v[1].abs() < 1e-6, "{v:?}");
    }
}
