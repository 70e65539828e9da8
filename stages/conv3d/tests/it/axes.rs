//! Per-axis kernels, strides, paddings and dilations (the video models' 1×3×3, 2×3×3/2 and
//! dilated layers): forward against the naive loops, backward against finite differences, the
//! cubic API against the general one, and thread-count independence.

use crate::naive::{self, Arr, Axes};
use crate::util::{random, rel_err, tensor, values};
use candle_core::{DType, Tensor, Var};
use conv3d::{
    conv3d, conv3d_with, conv_transpose3d, conv_transpose3d_with, Conv3dConfig, Conv3dParams,
    ConvTranspose3dConfig, ConvTranspose3dParams,
};

pub fn config(ax: Axes) -> Conv3dConfig {
    Conv3dConfig { stride: ax.stride, padding: ax.padding, dilation: ax.dilation }
}

pub fn tconfig(ax: Axes, output_padding: [usize; 3]) -> ConvTranspose3dConfig {
    ConvTranspose3dConfig {
        stride: ax.stride,
        padding: ax.padding,
        output_padding,
        dilation: ax.dilation,
    }
}

/// (input dims, kernel, axes) cases covering the video models' shapes at small sizes.
pub fn cases() -> Vec<([usize; 5], [usize; 3], Axes)> {
    let ax = |stride, padding, dilation| Axes { stride, padding, dilation };
    vec![
        // 1×3×3 "same" over time.
        ([2, 3, 2, 6, 5], [1, 3, 3], ax([1, 1, 1], [0, 1, 1], [1, 1, 1])),
        // 1×3×3 with stride 1×2×2.
        ([1, 2, 3, 7, 8], [1, 3, 3], ax([1, 2, 2], [0, 1, 1], [1, 1, 1])),
        // 2×3×3 with stride 2 on every axis.
        ([2, 2, 4, 6, 6], [2, 3, 3], ax([2, 2, 2], [0, 1, 1], [1, 1, 1])),
        // Dilations 2, 4, 6 at "same" padding.
        ([1, 2, 2, 9, 8], [1, 3, 3], ax([1, 1, 1], [0, 2, 2], [1, 2, 2])),
        ([1, 2, 1, 11, 10], [1, 3, 3], ax([1, 1, 1], [0, 4, 4], [1, 4, 4])),
        ([2, 1, 2, 13, 14], [1, 3, 3], ax([1, 1, 1], [0, 6, 6], [1, 6, 6])),
        // 2×1×1 valid over time.
        ([2, 3, 2, 4, 5], [2, 1, 1], ax([1, 1, 1], [0, 0, 0], [1, 1, 1])),
        // Everything different on every axis.
        ([1, 2, 7, 6, 9], [3, 2, 4], ax([2, 1, 3], [1, 0, 2], [2, 3, 1])),
        // 5×5 stride 2 (the single-frame models' 2-D layers, depth 1).
        ([2, 3, 1, 9, 10], [1, 5, 5], ax([1, 2, 2], [0, 2, 2], [1, 1, 1])),
    ]
}

#[test]
fn conv3d_with_matches_naive() {
    for (i, (xdims, k, ax)) in cases().into_iter().enumerate() {
        let x = random(xdims, 700 + i as u64);
        let w = random([3, xdims[1], k[0], k[1], k[2]], 800 + i as u64);
        let want = naive::conv3d_axes(&x, &w, ax);
        for dtype in [DType::F32, DType::F64] {
            let got = conv3d_with(&tensor(&x, dtype), &tensor(&w, dtype), &config(ax)).unwrap();
            assert_eq!(got.dims(), want.dims, "case {i} shape");
            let tol = if dtype == DType::F32 { 1e-5 } else { 1e-12 };
            let err = rel_err(&values(&got), &want.data);
            assert!(err < tol, "case {i} {ax:?} {dtype:?}: {err}");
        }
    }
}

#[test]
fn conv_transpose3d_with_matches_naive() {
    for (i, (xdims, k, ax)) in cases().into_iter().enumerate() {
        // Every output padding below max(stride, dilation) on the last axis, 0 elsewhere.
        let last = ax.stride[2].max(ax.dilation[2]);
        for q in 0..last {
            let out_pad = [0, 0, q];
            let x = random(xdims, 900 + i as u64);
            let w = random([xdims[1], 2, k[0], k[1], k[2]], 950 + i as u64);
            let want = naive::conv_transpose3d_axes(&x, &w, ax, out_pad);
            for dtype in [DType::F32, DType::F64] {
                let got = conv_transpose3d_with(
                    &tensor(&x, dtype),
                    &tensor(&w, dtype),
                    &tconfig(ax, out_pad),
                )
                .unwrap();
                assert_eq!(got.dims(), want.dims, "case {i} q{q} shape");
                let tol = if dtype == DType::F32 { 1e-5 } else { 1e-12 };
                let err = rel_err(&values(&got), &want.data);
                assert!(err < tol, "case {i} q{q} {ax:?} {dtype:?}: {err}");
            }
        }
    }
}

/// `L = Σ f(x, w) · r`: gradients in `x` and `w` against central differences of every entry.
fn check_gradients(f: &dyn Fn(&Tensor, &Tensor) -> Tensor, x: &Arr, w: &Arr, seed: u64) {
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
    let eps = 1e-3;
    let diff = |a: &Arr, i: usize, in_w: bool| {
        let mut p = a.clone();
        let mut m = a.clone();
        p.data[i] += eps;
        m.data[i] -= eps;
        if in_w {
            (loss(x, &p) - loss(x, &m)) / (2.0 * eps)
        } else {
            (loss(&p, w) - loss(&m, w)) / (2.0 * eps)
        }
    };
    let fx: Vec<f64> = (0..x.data.len()).map(|i| diff(x, i, false)).collect();
    let fw: Vec<f64> = (0..w.data.len()).map(|i| diff(w, i, true)).collect();
    assert!(rel_err(&gx, &fx) < 1e-9, "input gradient: {}", rel_err(&gx, &fx));
    assert!(rel_err(&gw, &fw) < 1e-9, "weight gradient: {}", rel_err(&gw, &fw));
}

#[test]
fn per_axis_gradients_match_finite_differences() {
    for (i, (xdims, k, ax)) in cases().into_iter().enumerate() {
        let x = random(xdims, 1100 + i as u64);
        let w = random([2, xdims[1], k[0], k[1], k[2]], 1150 + i as u64);
        let c = config(ax);
        check_gradients(&|x, w| conv3d_with(x, w, &c).unwrap(), &x, &w, 1200 + i as u64);

        let xt = random(xdims, 1300 + i as u64);
        let wt = random([xdims[1], 2, k[0], k[1], k[2]], 1350 + i as u64);
        let tc = tconfig(ax, [0, 0, ax.stride[2] - 1]);
        check_gradients(&|x, w| conv_transpose3d_with(x, w, &tc).unwrap(), &xt, &wt, 1400);
    }
}

#[test]
fn large_planes_are_cut_into_line_slabs() {
    // A 1×3×3 layer on 2 frames of 64×64 (4096 voxels a plane, more than a block's columns),
    // at stride 1 and dilation 2: forward against the naive loops, gradients directionally.
    let ax = Axes { stride: [1, 1, 1], padding: [0, 2, 2], dilation: [1, 2, 2] };
    let x = random([2, 2, 2, 64, 64], 61);
    let w = random([3, 2, 1, 3, 3], 62);
    let want = naive::conv3d_axes(&x, &w, ax);
    let got = conv3d_with(&tensor(&x, DType::F64), &tensor(&w, DType::F64), &config(ax)).unwrap();
    assert!(rel_err(&values(&got), &want.data) < 1e-12);
    let wt = random([2, 3, 1, 3, 3], 63);
    let xt = random([2, 2, 2, 64, 64], 64);
    let want = naive::conv_transpose3d_axes(&xt, &wt, ax, [0; 3]);
    let got = conv_transpose3d_with(
        &tensor(&xt, DType::F64),
        &tensor(&wt, DType::F64),
        &tconfig(ax, [0; 3]),
    )
    .unwrap();
    assert!(rel_err(&values(&got), &want.data) < 1e-12);
    let c = config(ax);
    crate::blocks::check_directional(&|x, w| conv3d_with(x, w, &c).unwrap(), &x, &w, 65);
}

#[test]
fn cubic_api_is_the_general_one() {
    let x = tensor(&random([3, 2, 6, 7, 8], 71), DType::F32);
    let w = tensor(&random([4, 2, 4, 4, 4], 72), DType::F32);
    let p = Conv3dParams { stride: 2, padding: 1 };
    let bits = |t: Tensor| -> Vec<u32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
    };
    assert_eq!(bits(conv3d(&x, &w, p).unwrap()), bits(conv3d_with(&x, &w, &p.into()).unwrap()));
    let wt = tensor(&random([2, 4, 4, 4, 4], 73), DType::F32);
    let tp = ConvTranspose3dParams { stride: 2, padding: 1, output_padding: 1 };
    assert_eq!(
        bits(conv_transpose3d(&x, &wt, tp).unwrap()),
        bits(conv_transpose3d_with(&x, &wt, &tp.into()).unwrap())
    );
    // The cubic API keeps refusing other kernels; the general one takes them.
    let flat = tensor(&random([4, 2, 1, 3, 3], 74), DType::F32);
    assert!(conv3d(&x, &flat, p).is_err());
    assert!(conv3d_with(&x, &flat, &Conv3dConfig::default()).is_ok());
}

#[test]
fn bad_configurations_are_errors() {
    let x = tensor(&random([1, 2, 2, 6, 6], 81), DType::F32);
    let w = tensor(&random([3, 2, 1, 3, 3], 82), DType::F32);
    let c = |stride, padding, dilation| Conv3dConfig { stride, padding, dilation };
    assert!(conv3d_with(&x, &w, &c([1, 0, 1], [0; 3], [1; 3])).is_err());
    assert!(conv3d_with(&x, &w, &c([1; 3], [0; 3], [1, 0, 1])).is_err());
    // Dilation 3 makes a 3-tap kernel reach 7 > 6.
    assert!(conv3d_with(&x, &w, &c([1; 3], [0; 3], [1, 3, 1])).is_err());
    assert!(conv3d_with(&x, &w, &c([1; 3], [0; 3], [1, 2, 1])).is_ok());
    let wt = tensor(&random([2, 3, 1, 3, 3], 83), DType::F32);
    let t = |output_padding, dilation| ConvTranspose3dConfig {
        stride: [1, 2, 2],
        padding: [0; 3],
        output_padding,
        dilation,
    };
    assert!(conv_transpose3d_with(&x, &wt, &t([0, 2, 0], [1; 3])).is_err());
    assert!(conv_transpose3d_with(&x, &wt, &t([0, 2, 0], [1, 3, 1])).is_ok());
}

#[test]
fn dilated_and_sliced_layers_are_thread_independent() {
    let run = || {
        let x = Var::from_tensor(&tensor(&random([5, 3, 2, 64, 40], 91), DType::F32)).unwrap();
        let w = Var::from_tensor(&tensor(&random([4, 3, 2, 3, 3], 92), DType::F32)).unwrap();
        let c = Conv3dConfig { stride: [1, 1, 1], padding: [0, 4, 4], dilation: [1, 4, 4] };
        let y = conv3d_with(x.as_tensor(), w.as_tensor(), &c).unwrap();
        let grads = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        let bits = |t: &Tensor| -> Vec<u32> {
            t.flatten_all().unwrap().to_vec1::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
        };
        [bits(&y), bits(grads.get(x.as_tensor()).unwrap()), bits(grads.get(w.as_tensor()).unwrap())]
    };
    let with = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap().install(run);
    let one = with(1);
    assert_eq!(one, with(2));
    assert_eq!(one, with(3));
}
