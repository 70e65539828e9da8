//! Forward passes against the naive reference, shapes against PyTorch's formulas, bad input.

use crate::naive;
use crate::util::{random, rel_err, tensor, values};
use candle_core::{DType, Device, Tensor};
use conv3d::{conv3d, conv_transpose3d, Conv3dParams, ConvTranspose3dParams};

/// (batch, cin, cout, spatial dims, k) combinations with odd sizes.
const SHAPES: &[(usize, usize, usize, [usize; 3], usize)] = &[
    (1, 1, 1, [5, 5, 5], 3),
    (2, 3, 2, [7, 5, 6], 3),
    (3, 2, 3, [5, 6, 7], 2),
    (2, 3, 5, [6, 5, 4], 4),
    (1, 2, 3, [4, 3, 5], 1),
];

#[test]
fn conv3d_matches_naive() {
    let mut seed = 0;
    for &(n, cin, cout, [d, h, w], k) in SHAPES {
        for stride in 1..=3 {
            for padding in 0..=2 {
                if [d, h, w].iter().any(|&l| l + 2 * padding < k) {
                    continue;
                }
                seed += 1;
                let x = random([n, cin, d, h, w], seed);
                let wt = random([cout, cin, k, k, k], seed + 1000);
                let want = naive::conv3d(&x, &wt, stride, padding);
                for dtype in [DType::F32, DType::F64] {
                    let got = conv3d(
                        &tensor(&x, dtype),
                        &tensor(&wt, dtype),
                        Conv3dParams { stride, padding },
                    )
                    .expect("conv3d");
                    assert_eq!(got.dims(), want.dims, "shape for s={stride} p={padding}");
                    let tol = if dtype == DType::F32 { 1e-5 } else { 1e-12 };
                    let err = rel_err(&values(&got), &want.data);
                    assert!(
                        err < tol,
                        "conv3d {dtype:?} {:?} k{k} s{stride} p{padding}: {err}",
                        x.dims
                    );
                }
            }
        }
    }
}

#[test]
fn conv_transpose3d_matches_naive() {
    let mut seed = 500;
    for &(n, cin, cout, [d, h, w], k) in SHAPES {
        for stride in 1..=3 {
            for padding in 0..=2 {
                for output_padding in 0..stride {
                    let p = ConvTranspose3dParams { stride, padding, output_padding };
                    if [d, h, w]
                        .iter()
                        .any(|&l| (l - 1) * stride + k + output_padding <= 2 * padding)
                    {
                        continue;
                    }
                    seed += 1;
                    let x = random([n, cin, d, h, w], seed);
                    let wt = random([cin, cout, k, k, k], seed + 1000);
                    let want = naive::conv_transpose3d(&x, &wt, stride, padding, output_padding);
                    for dtype in [DType::F32, DType::F64] {
                        let got = conv_transpose3d(&tensor(&x, dtype), &tensor(&wt, dtype), p)
                            .expect("conv_transpose3d");
                        assert_eq!(got.dims(), want.dims, "shape for {p:?}");
                        let tol = if dtype == DType::F32 { 1e-5 } else { 1e-12 };
                        let err = rel_err(&values(&got), &want.data);
                        assert!(
                            err < tol,
                            "conv_transpose3d {dtype:?} {:?} k{k} {p:?}: {err}",
                            x.dims
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn dcgan_layer_shapes_are_pytorchs() {
    let x = Tensor::zeros((2, 3, 16, 16, 16), DType::F32, &Device::Cpu).unwrap();
    let w = Tensor::zeros((5, 3, 4, 4, 4), DType::F32, &Device::Cpu).unwrap();
    let y = conv3d(&x, &w, Conv3dParams { stride: 2, padding: 1 }).unwrap();
    assert_eq!(y.dims(), &[2, 5, 8, 8, 8]);
    let wt = Tensor::zeros((5, 3, 4, 4, 4), DType::F32, &Device::Cpu).unwrap();
    let p = ConvTranspose3dParams { stride: 2, padding: 1, output_padding: 0 };
    let z = conv_transpose3d(&y, &wt, p).unwrap();
    assert_eq!(z.dims(), &[2, 3, 16, 16, 16]);
}

#[test]
fn non_contiguous_inputs_give_the_same_result() {
    let x = random([2, 3, 5, 6, 7], 7);
    let wt = random([4, 3, 3, 3, 3], 8);
    let xt = tensor(&x, DType::F32);
    let wtt = tensor(&wt, DType::F32);
    // The same values, stored with D and W swapped and then permuted back: a strided view.
    let x_strided = xt.transpose(2, 4).unwrap().contiguous().unwrap().transpose(2, 4).unwrap();
    assert!(!x_strided.is_contiguous());
    let w_strided = wtt.transpose(0, 1).unwrap().contiguous().unwrap().transpose(0, 1).unwrap();
    assert!(!w_strided.is_contiguous());
    let p = Conv3dParams { stride: 2, padding: 1 };
    let a = values(&conv3d(&xt, &wtt, p).unwrap());
    let b = values(&conv3d(&x_strided, &w_strided, p).unwrap());
    assert_eq!(a, b);
    let wtr = random([3, 4, 3, 3, 3], 9);
    let wtr = tensor(&wtr, DType::F32);
    let wtr_strided = wtr.transpose(0, 1).unwrap().contiguous().unwrap().transpose(0, 1).unwrap();
    let tp = ConvTranspose3dParams { stride: 2, padding: 1, output_padding: 1 };
    let a = values(&conv_transpose3d(&xt, &wtr, tp).unwrap());
    let b = values(&conv_transpose3d(&x_strided, &wtr_strided, tp).unwrap());
    assert_eq!(a, b);
}

#[test]
fn bad_shapes_are_errors() {
    let dev = &Device::Cpu;
    let x = Tensor::zeros((1, 3, 4, 4, 4), DType::F32, dev).unwrap();
    let p = Conv3dParams { stride: 1, padding: 0 };
    let wrong_cin = Tensor::zeros((2, 4, 3, 3, 3), DType::F32, dev).unwrap();
    assert!(conv3d(&x, &wrong_cin, p).is_err());
    let not_cubic = Tensor::zeros((2, 3, 3, 2, 3), DType::F32, dev).unwrap();
    assert!(conv3d(&x, &not_cubic, p).is_err());
    let too_big = Tensor::zeros((2, 3, 5, 5, 5), DType::F32, dev).unwrap();
    assert!(conv3d(&x, &too_big, p).is_err());
    let four_d = Tensor::zeros((3, 4, 4, 4), DType::F32, dev).unwrap();
    assert!(conv3d(&four_d, &wrong_cin, p).is_err());
    let w = Tensor::zeros((2, 3, 3, 3, 3), DType::F32, dev).unwrap();
    assert!(conv3d(&x, &w, Conv3dParams { stride: 0, padding: 0 }).is_err());
    assert!(conv3d(&x.to_dtype(DType::F64).unwrap(), &w, p).is_err());
    let wt = Tensor::zeros((3, 2, 3, 3, 3), DType::F32, dev).unwrap();
    let bad_op = ConvTranspose3dParams { stride: 2, padding: 0, output_padding: 2 };
    assert!(conv_transpose3d(&x, &wt, bad_op).is_err());
    assert!(conv_transpose3d(&x, &w, ConvTranspose3dParams::default()).is_err());
}
