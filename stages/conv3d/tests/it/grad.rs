//! Backward passes (input and weight, both ops) against central finite differences.
//!
//! The loss is `L = Σ out · r` with a fixed random `r`. It is linear in each argument, so the
//! central difference is exact up to rounding and the comparison in f64 can be tight.

use crate::naive::Arr;
use crate::util::{random, rel_err, tensor, values};
use candle_core::{DType, Tensor, Var};
use conv3d::{conv3d, conv_transpose3d, Conv3dParams, ConvTranspose3dParams};

/// Which op a case exercises.
#[derive(Clone, Copy, Debug)]
enum Op {
    Conv(Conv3dParams),
    Transpose(ConvTranspose3dParams),
}

fn apply(op: Op, x: &Tensor, w: &Tensor) -> Tensor {
    match op {
        Op::Conv(p) => conv3d(x, w, p),
        Op::Transpose(p) => conv_transpose3d(x, w, p),
    }
    .expect("op")
}

fn loss(op: Op, x: &Arr, w: &Arr, r: &Tensor) -> f64 {
    let out = apply(op, &tensor(x, DType::F64), &tensor(w, DType::F64));
    out.mul(r).unwrap().sum_all().unwrap().to_scalar::<f64>().unwrap()
}

/// Central differences of the loss in every entry of `x` (or `w` when `in_weight`).
fn finite_difference(op: Op, x: &Arr, w: &Arr, r: &Tensor, in_weight: bool) -> Vec<f64> {
    let eps = 1e-3;
    let len = if in_weight { w.data.len() } else { x.data.len() };
    (0..len)
        .map(|i| {
            let (mut xp, mut wp) = (x.clone(), w.clone());
            let (mut xm, mut wm) = (x.clone(), w.clone());
            if in_weight {
                wp.data[i] += eps;
                wm.data[i] -= eps;
            } else {
                xp.data[i] += eps;
                xm.data[i] -= eps;
            }
            (loss(op, &xp, &wp, r) - loss(op, &xm, &wm, r)) / (2.0 * eps)
        })
        .collect()
}

fn check(op: Op, xdims: [usize; 5], wdims: [usize; 5], seed: u64) {
    let x = random(xdims, seed);
    let w = random(wdims, seed + 1);
    for dtype in [DType::F64, DType::F32] {
        let xv = Var::from_tensor(&tensor(&x, dtype)).unwrap();
        let wv = Var::from_tensor(&tensor(&w, dtype)).unwrap();
        let out = apply(op, xv.as_tensor(), wv.as_tensor());
        let r = tensor(&random(out.dims().try_into().unwrap(), seed + 2), DType::F64);
        let loss_t = out.mul(&r.to_dtype(dtype).unwrap()).unwrap().sum_all().unwrap();
        let grads = loss_t.backward().unwrap();
        let gx = values(grads.get(xv.as_tensor()).expect("input gradient"));
        let gw = values(grads.get(wv.as_tensor()).expect("weight gradient"));
        let fx = finite_difference(op, &x, &w, &r, false);
        let fw = finite_difference(op, &x, &w, &r, true);
        let tol = if dtype == DType::F64 { 1e-9 } else { 1e-5 };
        let (ex, ew) = (rel_err(&gx, &fx), rel_err(&gw, &fw));
        assert!(ex < tol, "{op:?} {xdims:?} {dtype:?}: input gradient error {ex}");
        assert!(ew < tol, "{op:?} {xdims:?} {dtype:?}: weight gradient error {ew}");
    }
}

#[test]
fn conv3d_gradients_match_finite_differences() {
    let mut seed = 100;
    for (xdims, k) in [([2, 2, 5, 4, 3], 3), ([1, 3, 5, 5, 6], 2), ([2, 1, 6, 5, 5], 4)] {
        for stride in 1..=3 {
            for padding in 0..=2 {
                if xdims[2..].iter().any(|&l| l + 2 * padding < k) {
                    continue;
                }
                seed += 3;
                let wdims = [3, xdims[1], k, k, k];
                check(Op::Conv(Conv3dParams { stride, padding }), xdims, wdims, seed);
            }
        }
    }
}

#[test]
fn conv_transpose3d_gradients_match_finite_differences() {
    let mut seed = 200;
    for (xdims, k) in [([2, 2, 3, 4, 3], 3), ([1, 3, 3, 2, 3], 2), ([2, 1, 3, 3, 2], 4)] {
        for stride in 1..=3 {
            for padding in 0..=2 {
                let output_padding = stride - 1;
                if xdims[2..].iter().any(|&l| (l - 1) * stride + k + output_padding <= 2 * padding)
                {
                    continue;
                }
                seed += 3;
                let wdims = [xdims[1], 3, k, k, k];
                let p = ConvTranspose3dParams { stride, padding, output_padding };
                check(Op::Transpose(p), xdims, wdims, seed);
            }
        }
    }
}
