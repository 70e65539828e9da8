//! Shapes large enough that the kernels split the col matrix into several row blocks and
//! several output-plane slabs: forward against the naive loops, gradients against directional
//! finite differences (exact for these bilinear losses up to rounding).

use crate::naive::{self, Arr};
use crate::util::{random, rel_err, tensor, values};
use candle_core::{DType, Tensor, Var};
use conv3d::{conv3d, conv_transpose3d, Conv3dParams, ConvTranspose3dParams};

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Checks `⟨∇ₓL, v⟩ = (L(x + v) − L(x − v)) / 2` for random directions `v`, in `x` and in `w`.
pub fn check_directional(f: &dyn Fn(&Tensor, &Tensor) -> Tensor, x: &Arr, w: &Arr, seed: u64) {
    let xv = Var::from_tensor(&tensor(x, DType::F64)).unwrap();
    let wv = Var::from_tensor(&tensor(w, DType::F64)).unwrap();
    let out = f(xv.as_tensor(), wv.as_tensor());
    let r = tensor(&random(out.dims().try_into().unwrap(), seed), DType::F64);
    let grads = out.mul(&r).unwrap().sum_all().unwrap().backward().unwrap();
    let gx = values(grads.get(xv.as_tensor()).unwrap());
    let gw = values(grads.get(wv.as_tensor()).unwrap());
    let loss = |x: &Arr, w: &Arr| -> f64 {
        let o = f(&tensor(x, DType::F64), &tensor(w, DType::F64));
        o.mul(&r).unwrap().sum_all().unwrap().to_scalar::<f64>().unwrap()
    };
    for dir in 0..2 {
        let vx = random(x.dims, seed + 10 + dir);
        let vw = random(w.dims, seed + 20 + dir);
        let shift = |a: &Arr, v: &Arr, sign: f64| Arr {
            dims: a.dims,
            data: a.data.iter().zip(&v.data).map(|(p, q)| p + sign * q).collect(),
        };
        let fd_x = (loss(&shift(x, &vx, 1.0), w) - loss(&shift(x, &vx, -1.0), w)) / 2.0;
        let fd_w = (loss(x, &shift(w, &vw, 1.0)) - loss(x, &shift(w, &vw, -1.0))) / 2.0;
        let (ax, aw) = (dot(&gx, &vx.data), dot(&gw, &vw.data));
        assert!((ax - fd_x).abs() < 1e-9 * fd_x.abs().max(1.0), "input: {ax} vs {fd_x}");
        assert!((aw - fd_w).abs() < 1e-9 * fd_w.abs().max(1.0), "weight: {aw} vs {fd_w}");
    }
}

#[test]
fn conv3d_with_several_blocks() {
    // Output 20×12×12 = 2880 voxels (two slabs), 2·27 = 54 col rows (two row blocks).
    let x = random([3, 2, 22, 14, 14], 31);
    let w = random([3, 2, 3, 3, 3], 32);
    let p = Conv3dParams { stride: 1, padding: 0 };
    let want = naive::conv3d(&x, &w, 1, 0);
    let got = conv3d(&tensor(&x, DType::F64), &tensor(&w, DType::F64), p).unwrap();
    assert!(rel_err(&values(&got), &want.data) < 1e-12);
    check_directional(&|x, w| conv3d(x, w, p).unwrap(), &x, &w, 33);
}

#[test]
fn conv_transpose3d_with_several_blocks() {
    // Input 15×12×12 = 2160 voxels (two slabs), 3·64 = 192 col rows (several row blocks).
    let x = random([2, 2, 15, 12, 12], 41);
    let w = random([2, 3, 4, 4, 4], 42);
    let p = ConvTranspose3dParams { stride: 2, padding: 1, output_padding: 1 };
    let want = naive::conv_transpose3d(&x, &w, 2, 1, 1);
    let got = conv_transpose3d(&tensor(&x, DType::F64), &tensor(&w, DType::F64), p).unwrap();
    assert!(rel_err(&values(&got), &want.data) < 1e-12);
    check_directional(&|x, w| conv_transpose3d(x, w, p).unwrap(), &x, &w, 43);
}

#[test]
fn gan_geometry_at_the_specialized_widths() {
    // Kernel 4, stride 2, padding 1 (the GAN's layers) with output rows 4, 8, 16 and 32 wide:
    // the widths whose runs the kernels copy with compile-time lengths; 5 takes the general path.
    for (i, ow) in [4usize, 5, 8, 16, 32].into_iter().enumerate() {
        let seed = 50 + 10 * i as u64;
        let x = random([2, 3, 4, 6, 2 * ow], seed);
        let w = random([2, 3, 4, 4, 4], seed + 1);
        let p = Conv3dParams { stride: 2, padding: 1 };
        let want = naive::conv3d(&x, &w, 2, 1);
        let got = conv3d(&tensor(&x, DType::F64), &tensor(&w, DType::F64), p).unwrap();
        assert_eq!(got.dims(), want.dims, "width {ow}");
        assert!(rel_err(&values(&got), &want.data) < 1e-12, "conv3d width {ow}");
        check_directional(&|x, w| conv3d(x, w, p).unwrap(), &x, &w, seed + 2);

        let xt = random([2, 2, 2, 3, ow], seed + 3);
        let wt = random([2, 3, 4, 4, 4], seed + 4);
        let pt = ConvTranspose3dParams { stride: 2, padding: 1, output_padding: 0 };
        let want = naive::conv_transpose3d(&xt, &wt, 2, 1, 0);
        let got = conv_transpose3d(&tensor(&xt, DType::F64), &tensor(&wt, DType::F64), pt).unwrap();
        assert!(rel_err(&values(&got), &want.data) < 1e-12, "conv_transpose3d width {ow}");
        check_directional(&|x, w| conv_transpose3d(x, w, pt).unwrap(), &xt, &wt, seed + 5);
    }
}
