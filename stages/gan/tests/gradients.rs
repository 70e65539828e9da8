//! Acceptance 1 (our half): batch norm and minibatch discrimination against finite differences
//! on small odd shapes, and the fused CPU batch-norm kernel against its candle-op composition.

use candle_core::{DType, Device, Tensor, Var};
use gan::batchnorm::{bn_act_composite, bn_act_train, Activation};
use gan::mbd::{mbd, mbd_composite};
use rand::Rng;

fn random(shape: &[usize], seed: u64, dtype: DType) -> Tensor {
    let n: usize = shape.iter().product();
    let mut r = gan::rng::stream(seed, "test", 0);
    let v: Vec<f64> = (0..n).map(|_| r.random_range(-1.0..1.0)).collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap().to_dtype(dtype).unwrap()
}

/// Central finite differences of `f` with respect to every entry of `inputs[which]`, compared
/// with the autograd gradient.
fn check_fd(inputs: &[Tensor], which: usize, f: &dyn Fn(&[Tensor]) -> Tensor, eps: f64, tol: f64) {
    let vars: Vec<Var> = inputs.iter().map(|t| Var::from_tensor(t).unwrap()).collect();
    let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let grads = f(&ts).backward().unwrap();
    let analytic: Vec<f64> = grads
        .get(vars[which].as_tensor())
        .expect("a gradient")
        .to_dtype(DType::F64)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let base: Vec<f64> =
        inputs[which].to_dtype(DType::F64).unwrap().flatten_all().unwrap().to_vec1().unwrap();
    let shape = inputs[which].dims().to_vec();
    let eval = |k: usize, delta: f64| -> f64 {
        let mut v = base.clone();
        v[k] += delta;
        let mut args: Vec<Tensor> = inputs.to_vec();
        args[which] = Tensor::from_vec(v, shape.as_slice(), &Device::Cpu)
            .unwrap()
            .to_dtype(inputs[which].dtype())
            .unwrap();
        f(&args).to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
    };
    for (k, &a) in analytic.iter().enumerate() {
        let fd = (eval(k, eps) - eval(k, -eps)) / (2.0 * eps);
        assert!(
            (fd - a).abs() <= tol * (1.0 + fd.abs().max(a.abs())),
            "input {which} entry {k}: finite difference {fd} vs autograd {a}"
        );
    }
}

#[test]
fn batch_norm_composite_matches_finite_differences() {
    // (N, C, D, H, W) = (3, 2, 3, 1, 2): odd sizes; a random linear read-out of the output.
    let shape = [3, 2, 3, 1, 2];
    let x = random(&shape, 1, DType::F64);
    let gamma = (random(&[2], 2, DType::F64) + 1.5).unwrap();
    let beta = random(&[2], 3, DType::F64);
    let r = random(&shape, 4, DType::F64);
    for act in [Activation::Identity, Activation::LeakyRelu] {
        let f = |a: &[Tensor]| {
            let (y, _, _) = bn_act_composite(&a[0], &a[1], &a[2], act).unwrap();
            (y * &r).unwrap().sum_all().unwrap()
        };
        for which in 0..3 {
            check_fd(&[x.clone(), gamma.clone(), beta.clone()], which, &f, 1e-6, 1e-5);
        }
    }
}

#[test]
fn fused_batch_norm_matches_finite_differences() {
    // The fused kernel is f32: coarser steps and tolerance.
    let shape = [4, 3, 3, 2, 1];
    let x = random(&shape, 5, DType::F32);
    let gamma = (random(&[3], 6, DType::F32) + 1.5).unwrap();
    let beta = random(&[3], 7, DType::F32);
    let r = random(&shape, 8, DType::F32);
    let f = |a: &[Tensor]| {
        let (y, _, _) = bn_act_train(&a[0], &a[1], &a[2], Activation::Identity).unwrap();
        (y * &r).unwrap().sum_all().unwrap()
    };
    for which in 0..3 {
        check_fd(&[x.clone(), gamma.clone(), beta.clone()], which, &f, 1e-2, 2e-2);
    }
}

#[test]
fn fused_batch_norm_equals_the_composition() {
    let shape = [5, 4, 3, 3, 3];
    let x = random(&shape, 9, DType::F32);
    let gamma = (random(&[4], 10, DType::F32) + 1.0).unwrap();
    let beta = random(&[4], 11, DType::F32);
    let r = random(&shape, 12, DType::F32);
    for act in [Activation::Identity, Activation::Relu, Activation::LeakyRelu] {
        let mut results = Vec::new();
        for fused in [true, false] {
            let vx = Var::from_tensor(&x).unwrap();
            let vg = Var::from_tensor(&gamma).unwrap();
            let vb = Var::from_tensor(&beta).unwrap();
            let f = if fused { bn_act_train } else { bn_act_composite };
            let (y, mean, var) = f(vx.as_tensor(), vg.as_tensor(), vb.as_tensor(), act).unwrap();
            let grads = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            results.push(vec![
                flat(&y),
                flat(&mean),
                flat(&var),
                flat(grads.get(vx.as_tensor()).unwrap()),
                flat(grads.get(vg.as_tensor()).unwrap()),
                flat(grads.get(vb.as_tensor()).unwrap()),
            ]);
        }
        for (part, (a, b)) in results[0].iter().zip(&results[1]).enumerate() {
            for (p, q) in a.iter().zip(b) {
                assert!((p - q).abs() <= 1e-4 * (1.0 + q.abs()), "{act:?} part {part}: {p} vs {q}");
            }
        }
    }
}

#[test]
fn minibatch_discrimination_matches_finite_differences() {
    let (n, a, b, c) = (4, 5, 3, 2);
    let x = random(&[n, a], 13, DType::F64);
    let theta = random(&[a, b, c], 14, DType::F64);
    let log_scale = (random(&[b, c], 15, DType::F64) * 0.3).unwrap();
    let bias = random(&[b], 16, DType::F64);
    let r = random(&[n, a + b], 17, DType::F64);
    let f =
        |t: &[Tensor]| (mbd(&t[0], &t[1], &t[2], &t[3]).unwrap() * &r).unwrap().sum_all().unwrap();
    let inputs = [x, theta, log_scale, bias];
    for which in 0..4 {
        check_fd(&inputs, which, &f, 1e-6, 1e-5);
    }
}

#[test]
fn minibatch_discrimination_values_follow_the_definition() {
    // Naive reference: M = x·T with T weight-normalized; o_b(i) = Σ_{j≠i} exp(−‖M_ib − M_jb‖₁) + bias_b.
    let (n, a, b, c) = (3, 4, 2, 3);
    let x = random(&[n, a], 18, DType::F64);
    let theta = random(&[a, b, c], 19, DType::F64);
    let ls = (random(&[b, c], 20, DType::F64) * 0.5).unwrap();
    let bias = random(&[b], 21, DType::F64);
    let out: Vec<Vec<f64>> = mbd(&x, &theta, &ls, &bias).unwrap().to_vec2().unwrap();
    let xv: Vec<Vec<f64>> = x.to_vec2().unwrap();
    let tv: Vec<f64> = theta.flatten_all().unwrap().to_vec1().unwrap();
    let lv: Vec<f64> = ls.flatten_all().unwrap().to_vec1().unwrap();
    let bv: Vec<f64> = bias.to_vec1().unwrap();
    let t = |ia: usize, ib: usize, ic: usize| tv[(ia * b + ib) * c + ic];
    let mut m = vec![vec![vec![0.0; c]; b]; n];
    for ib in 0..b {
        for ic in 0..c {
            let norm = (0..a).map(|ia| t(ia, ib, ic).powi(2)).sum::<f64>().sqrt();
            for i in 0..n {
                m[i][ib][ic] = (0..a).map(|ia| xv[i][ia] * t(ia, ib, ic)).sum::<f64>()
                    * lv[ib * c + ic].exp()
                    / norm;
            }
        }
    }
    for i in 0..n {
        assert_eq!(&out[i][..a], &xv[i][..]);
        for ib in 0..b {
            let o: f64 = (0..n)
                .filter(|&j| j != i)
                .map(|j| (-(0..c).map(|ic| (m[i][ib][ic] - m[j][ib][ic]).abs()).sum::<f64>()).exp())
                .sum::<f64>()
                + bv[ib];
            assert!((out[i][a + ib] - o).abs() < 1e-12, "{} vs {o}", out[i][a + ib]);
        }
    }
}

#[test]
fn minibatch_discrimination_fused_kernels_match_the_composition() {
    // A = 700 rows of θ: several partial sums in the column-norm kernel.
    let (n, a, b, c) = (5, 700, 4, 3);
    for dtype in [DType::F64, DType::F32] {
        let x = random(&[n, a], 22, dtype);
        let theta = random(&[a, b, c], 23, dtype);
        let ls = (random(&[b, c], 24, dtype) * 0.3).unwrap();
        let bias = random(&[b], 25, dtype);
        let r = random(&[n, a + b], 26, dtype);
        let tol = if dtype == DType::F64 { 1e-10 } else { 1e-4 };
        let mut results = Vec::new();
        for fused in [true, false] {
            let vars: Vec<Var> =
                [&x, &theta, &ls, &bias].iter().map(|t| Var::from_tensor(t).unwrap()).collect();
            let t: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
            let f = if fused { mbd } else { mbd_composite };
            let out = f(&t[0], &t[1], &t[2], &t[3]).unwrap();
            let grads = (&out * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let flat = |t: &Tensor| -> Vec<f64> {
                t.to_dtype(DType::F64).unwrap().flatten_all().unwrap().to_vec1().unwrap()
            };
            let mut parts = vec![flat(&out)];
            parts.extend(vars.iter().map(|v| flat(grads.get(v.as_tensor()).unwrap())));
            results.push(parts);
        }
        for (part, (p, q)) in results[0].iter().zip(&results[1]).enumerate() {
            assert_eq!(p.len(), q.len());
            for (u, v) in p.iter().zip(q) {
                assert!(
                    (u - v).abs() <= tol * (1.0 + v.abs()),
                    "{dtype:?} part {part}: {u} vs {v}"
                );
            }
        }
    }
}
