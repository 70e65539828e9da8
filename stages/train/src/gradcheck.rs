//! Gradients against central finite differences: the oracle every model's tests use for its
//! layers (in f64, so that differences of 1e-6 are meaningful).

use candle_core::{Device, Tensor, Var};

/// Checks the autograd gradient of `f` (a scalar function of `inputs`, all f64 on the CPU)
/// against central differences at about `samples` coordinates of each input, to
/// `tolerance · (1 + |fd|)`. Panics naming the input and coordinate that differ.
pub fn check_gradients(
    inputs: &[Tensor],
    f: &dyn Fn(&[Tensor]) -> Tensor,
    samples: usize,
    tolerance: f64,
) {
    let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f64>().unwrap();
    let vars: Vec<Var> = inputs.iter().map(|t| Var::from_tensor(t).unwrap()).collect();
    let tensors: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let grads = f(&tensors).backward().unwrap();
    let eps = 1e-6;
    for (a, var) in vars.iter().enumerate() {
        let g = grads.get(var.as_tensor()).map(flat);
        let base = flat(var.as_tensor());
        for idx in (0..base.len()).step_by((base.len() / samples.max(1)).max(1)) {
            let eval = |d: f64| {
                let mut v = base.clone();
                v[idx] += d;
                let mut ins = inputs.to_vec();
                ins[a] = Tensor::from_vec(v, inputs[a].dims(), &Device::Cpu).unwrap();
                f(&ins).to_scalar::<f64>().unwrap()
            };
            let fd = (eval(eps) - eval(-eps)) / (2.0 * eps);
            let autograd = g.as_ref().map_or(0.0, |g| g[idx]);
            assert!(
                (fd - autograd).abs() < tolerance * (1.0 + fd.abs()),
                "input {a}[{idx}]: finite differences {fd}, autograd {autograd}"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_known_gradient_passes_and_a_wrong_one_fails() {
        let x = Tensor::new(&[0.3f64, -1.2, 2.0], &Device::Cpu).unwrap();
        check_gradients(
            std::slice::from_ref(&x),
            &|t| t[0].sqr().unwrap().sum_all().unwrap(),
            3,
            1e-6,
        );
        // detach() hides the gradient of the second term: the check must notice.
        let wrong = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            check_gradients(
                std::slice::from_ref(&x),
                &|t| {
                    (t[0].sqr().unwrap() + t[0].detach().exp().unwrap()).unwrap().sum_all().unwrap()
                },
                3,
                1e-6,
            )
        }));
        assert!(wrong.is_err());
    }
}
