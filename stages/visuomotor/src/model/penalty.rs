//! Gradient penalties without second-order gradients (`specs/visuomotor.md`: `wgan_gp`,
//! `dragan` and `cramer` penalize ‖∇ₓ critic‖, whose gradient with respect to the weights is a
//! second derivative, which candle's autograd does not have).
//!
//! The estimate: one first-order backward gives g = ∇ₓ critic(x̂) per sample, held constant as
//! the unit direction u = g/‖g‖; then
//!
//! ```text
//! ‖∇ₓ critic(x̂)‖ ≈ (critic(x̂ + h·u) − critic(x̂ − h·u)) / 2h
//! ```
//!
//! a central difference along u, which needs only the critic's forward pass and so has
//! ordinary first-order gradients with respect to the weights. Both its value and its gradient
//! agree with the exact ones to O(h²): the derivative of ‖∇ₓ critic‖ with respect to a weight θ
//! is uᵀ ∂(∇ₓ critic)/∂θ, exactly the derivative of the directional derivative along the fixed
//! u. This is an estimate, not the penalty itself: in f32 its error is about h² against a
//! rounding error of about ε/h, so the models use h = 1e-2 (relative error ~1e-4); the test
//! checks it in f64 against PyTorch's double backward.

use candle_core::{Result, Tensor, Var};

/// The estimate of ‖∇ₓ critic(x)‖ at each of `points` (N, …) (see the module docs); `critic`
/// maps a batch to one value per sample, (N).
pub fn gradient_norms(
    critic: &mut dyn FnMut(&Tensor) -> Result<Tensor>,
    points: &Tensor,
    h: f64,
) -> Result<Tensor> {
    let x = Var::from_tensor(&points.detach())?;
    let grads = critic(x.as_tensor())?.sum_all()?.backward()?;
    let n = points.dim(0)?;
    let g = match grads.get(x.as_tensor()) {
        Some(g) => g.detach(),
        None => return Tensor::zeros(n, points.dtype(), points.device()),
    };
    let norm = g.flatten_from(1)?.sqr()?.sum_keepdim(1)?.sqrt()?;
    let mut shape = vec![n];
    shape.extend(std::iter::repeat_n(1, points.rank() - 1));
    let u = g.broadcast_div(&(norm + 1e-30)?.reshape(shape)?)?;
    let step = (u * h)?;
    let plus = critic(&(points + &step)?)?;
    let minus = critic(&(points - &step)?)?;
    (plus - minus)? / (2.0 * h)
}

/// The two-sided penalty `mean((‖∇ₓ critic‖ − 1)²)` at `points`, by [`gradient_norms`].
pub fn gradient_penalty(
    critic: &mut dyn FnMut(&Tensor) -> Result<Tensor>,
    points: &Tensor,
    h: f64,
) -> Result<Tensor> {
    (gradient_norms(critic, points, h)? - 1.0)?.sqr()?.mean_all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use serde_json::Value;

    const FIXTURE: &str = include_str!("fixtures/penalty.json");

    fn tensor(v: &Value) -> Tensor {
        fn flat(v: &Value, out: &mut Vec<f64>, dims: &mut Vec<usize>, depth: usize) {
            match v {
                Value::Array(items) => {
                    if dims.len() == depth {
                        dims.push(items.len());
                    }
                    for item in items {
                        flat(item, out, dims, depth + 1);
                    }
                }
                other => out.push(other.as_f64().unwrap()),
            }
        }
        let (mut out, mut dims) = (Vec::new(), Vec::new());
        flat(v, &mut out, &mut dims, 0);
        Tensor::from_vec(out, dims, &Device::Cpu).unwrap()
    }

    fn max_rel(a: &Tensor, b: &Tensor) -> f64 {
        let a = a.flatten_all().unwrap().to_vec1::<f64>().unwrap();
        let b = b.flatten_all().unwrap().to_vec1::<f64>().unwrap();
        let scale = b.iter().fold(1e-3f64, |m, v| m.max(v.abs()));
        a.iter().zip(&b).map(|(x, y)| (x - y).abs() / scale).fold(0.0, f64::max)
    }

    /// Each case: the penalty and its gradients against PyTorch's double backward.
    #[test]
    fn penalties_match_the_exact_gradient_norm_of_pytorch() {
        let fixture: Value = serde_json::from_str(FIXTURE).unwrap();
        for name in ["wgan_gp", "dragan", "cramer"] {
            let case = &fixture["cases"][name];
            let keys = ["w1", "b1", "w2", "b2"];
            let vars: Vec<Var> = keys
                .iter()
                .map(|k| Var::from_tensor(&tensor(&case["params"][k])).unwrap())
                .collect();
            let h = |x: &Tensor| -> Result<Tensor> {
                let hidden = x
                    .matmul(&vars[0].as_tensor().t()?)?
                    .broadcast_add(vars[1].as_tensor())?
                    .tanh()?;
                hidden.matmul(&vars[2].as_tensor().t()?)?.broadcast_add(vars[3].as_tensor())
            };
            let other = if name == "cramer" { Some(tensor(&case["other"])) } else { None };
            let mut critic = |x: &Tensor| -> Result<Tensor> {
                let out = h(x)?;
                match &other {
                    None => out.squeeze(1),
                    Some(o) => {
                        let norm = |t: Tensor| t.sqr()?.sum(1)?.sqrt();
                        norm((&out - h(o)?)?)? - norm(out)?
                    }
                }
            };
            let points = tensor(&case["points"]);
            let norms = gradient_norms(&mut critic, &points, 1e-4).unwrap();
            let want = tensor(&case["gradient_norms"]);
            assert!(max_rel(&norms, &want) < 1e-7, "{name}: norms {norms} vs {want}");
            let penalty = gradient_penalty(&mut critic, &points, 1e-4).unwrap();
            let value = penalty.to_scalar::<f64>().unwrap();
            let exact = case["penalty"].as_f64().unwrap();
            assert!(
                (value - exact).abs() < 1e-7 * exact.abs().max(1.0),
                "{name}: {value} vs {exact}"
            );
            let grads = penalty.backward().unwrap();
            for (k, var) in keys.iter().zip(&vars) {
                let want = tensor(&case["grads"][k]);
                let got = grads
                    .get(var.as_tensor())
                    .cloned()
                    .unwrap_or_else(|| want.zeros_like().unwrap());
                let err = max_rel(&got, &want);
                assert!(err < 1e-6, "{name}: gradient of {k} off by {err}:\n{got}\nvs\n{want}");
            }
        }
    }

    #[test]
    fn a_linear_critic_has_its_weight_norm_as_gradient_norm() {
        // critic(x) = w·x: ‖∇‖ = ‖w‖ everywhere, exactly (no curvature).
        let w = Tensor::new(&[[3.0f64], [4.0]], &Device::Cpu).unwrap();
        let mut critic = |x: &Tensor| x.matmul(&w)?.squeeze(1);
        let x = Tensor::new(&[[0.5f64, -1.0], [2.0, 0.0], [0.0, 0.0]], &Device::Cpu).unwrap();
        let norms = gradient_norms(&mut critic, &x, 1e-2).unwrap().to_vec1::<f64>().unwrap();
        for v in norms {
            assert!((v - 5.0).abs() < 1e-12, "{v}");
        }
        let p = gradient_penalty(&mut critic, &x, 1e-2).unwrap().to_scalar::<f64>().unwrap();
        assert!((p - 16.0).abs() < 1e-10);
    }
}
