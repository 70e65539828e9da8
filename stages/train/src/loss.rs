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

/// (1/m) Σ wᵢ BCE(lᵢ, target): the mean BCE weighted per element (weights of mean 1 make it a
/// weighted average). Its gradient in lᵢ is wᵢ (σ(lᵢ) − target) / m. With every weight 1 it
/// equals [`bce_with_logits`] bit for bit (a product by 1.0 is exact).
pub fn weighted_bce_with_logits(logits: &Tensor, target: f64, weights: &Tensor) -> Result<Tensor> {
    bce_terms(logits, target)?.mul(weights)?.mean_all()
}

/// −(1/m) Σ wᵢ log σ(lᵢ): the generator loss weighted per sample (the paper's equation 10).
pub fn weighted_neg_log_sigmoid(logits: &Tensor, weights: &Tensor) -> Result<Tensor> {
    weighted_bce_with_logits(logits, 1.0, weights)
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

    /// The gradient of the weighted BCE in every logit, by autograd, against central finite
    /// differences and against the closed form wᵢ (σ(lᵢ) − y) / m, in f64.
    #[test]
    fn weighted_bce_gradient_matches_finite_differences() {
        let dev = Device::Cpu;
        let l = [-2.5f64, -0.3, 0.0, 0.9, 3.0, 7.5];
        let w = [0.0f64, 2.0, 1.0, 0.5, 1.7, 0.8];
        let weights = Tensor::new(&w, &dev).unwrap();
        for target in [0.0, 0.8, 1.0] {
            let loss = |v: &[f64]| -> f64 {
                let t = Tensor::new(v, &dev).unwrap();
                weighted_bce_with_logits(&t, target, &weights).unwrap().to_scalar::<f64>().unwrap()
            };
            let var = candle_core::Var::new(&l, &dev).unwrap();
            let grads = weighted_bce_with_logits(var.as_tensor(), target, &weights)
                .unwrap()
                .backward()
                .unwrap();
            let g = grads.get(var.as_tensor()).unwrap().to_vec1::<f64>().unwrap();
            for i in 0..l.len() {
                let eps = 1e-6;
                let (mut up, mut down) = (l, l);
                up[i] += eps;
                down[i] -= eps;
                let fd = (loss(&up) - loss(&down)) / (2.0 * eps);
                let sigma = 1.0 / (1.0 + (-l[i]).exp());
                let closed = w[i] * (sigma - target) / l.len() as f64;
                assert!(
                    (g[i] - fd).abs() < 1e-8,
                    "target {target}, logit {i}: {} vs fd {fd}",
                    g[i]
                );
                assert!(
                    (g[i] - closed).abs() < 1e-12,
                    "target {target}, logit {i}: {} vs {closed}",
                    g[i]
                );
            }
        }
    }

    #[test]
    fn unit_weights_are_the_plain_loss_bit_for_bit() {
        let dev = Device::Cpu;
        let l = Tensor::new(&[-3.1f32, -0.2, 0.0, 0.33, 5.0, 1e-3, -7.7], &dev).unwrap();
        let ones = Tensor::ones(7, candle_core::DType::F32, &dev).unwrap();
        for target in [0.0, 0.8, 1.0] {
            let a =
                weighted_bce_with_logits(&l, target, &ones).unwrap().to_scalar::<f32>().unwrap();
            let b = bce_with_logits(&l, target).unwrap().to_scalar::<f32>().unwrap();
            assert_eq!(a.to_bits(), b.to_bits(), "target {target}");
        }
    }
}
