//! The NCHW wrappers against naive 2-D loops (independent of the 3-D oracle) and finite
//! differences.

use crate::util::rel_err;
use candle_core::{DType, Device, Tensor, Var};
use conv3d::{conv2d, conv_transpose2d, Conv2dConfig, ConvTranspose2dConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random(len: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..len).map(|_| rng.random_range(-1.0..1.0)).collect()
}

/// The position `o·s − p + t·e` if it lies in `0..len`.
fn at(o: usize, t: usize, s: usize, p: usize, e: usize, len: usize) -> Option<usize> {
    let i = (o * s + t * e) as isize - p as isize;
    (i >= 0 && (i as usize) < len).then_some(i as usize)
}

/// Naive NCHW convolution; returns the output and its dims.
fn naive_conv2d(
    x: &[f64],
    xd: [usize; 4],
    w: &[f64],
    wd: [usize; 4],
    c: &Conv2dConfig,
) -> (Vec<f64>, [usize; 4]) {
    let [n, ci_n, h, wi] = xd;
    let [co_n, _, kh, kw] = wd;
    let out = |a: usize, l: usize, k: usize| {
        (l + 2 * c.padding[a] - c.dilation[a] * (k - 1) - 1) / c.stride[a] + 1
    };
    let (oh, ow) = (out(0, h, kh), out(1, wi, kw));
    let mut y = vec![0.0; n * co_n * oh * ow];
    for b in 0..n {
        for co in 0..co_n {
            for i in 0..oh {
                for j in 0..ow {
                    let mut acc = 0.0;
                    for ci in 0..ci_n {
                        for th in 0..kh {
                            let Some(ii) = at(i, th, c.stride[0], c.padding[0], c.dilation[0], h)
                            else {
                                continue;
                            };
                            for tw in 0..kw {
                                let Some(jj) =
                                    at(j, tw, c.stride[1], c.padding[1], c.dilation[1], wi)
                                else {
                                    continue;
                                };
                                acc += x[((b * ci_n + ci) * h + ii) * wi + jj]
                                    * w[((co * ci_n + ci) * kh + th) * kw + tw];
                            }
                        }
                    }
                    y[((b * co_n + co) * oh + i) * ow + j] = acc;
                }
            }
        }
    }
    (y, [n, co_n, oh, ow])
}

/// Naive NCHW transposed convolution with weight `(C_in, C_out, kh, kw)`.
fn naive_conv_transpose2d(
    x: &[f64],
    xd: [usize; 4],
    w: &[f64],
    wd: [usize; 4],
    c: &ConvTranspose2dConfig,
) -> (Vec<f64>, [usize; 4]) {
    let [n, ci_n, h, wi] = xd;
    let [_, co_n, kh, kw] = wd;
    let out = |a: usize, l: usize, k: usize| {
        (l - 1) * c.stride[a] + c.dilation[a] * (k - 1) + 1 + c.output_padding[a] - 2 * c.padding[a]
    };
    let (oh, ow) = (out(0, h, kh), out(1, wi, kw));
    let mut y = vec![0.0; n * co_n * oh * ow];
    for b in 0..n {
        for ci in 0..ci_n {
            for i in 0..h {
                for j in 0..wi {
                    let v = x[((b * ci_n + ci) * h + i) * wi + j];
                    for co in 0..co_n {
                        for th in 0..kh {
                            let Some(ii) = at(i, th, c.stride[0], c.padding[0], c.dilation[0], oh)
                            else {
                                continue;
                            };
                            for tw in 0..kw {
                                let Some(jj) =
                                    at(j, tw, c.stride[1], c.padding[1], c.dilation[1], ow)
                                else {
                                    continue;
                                };
                                y[((b * co_n + co) * oh + ii) * ow + jj] +=
                                    v * w[((ci * co_n + co) * kh + th) * kw + tw];
                            }
                        }
                    }
                }
            }
        }
    }
    (y, [n, co_n, oh, ow])
}

fn t(v: &[f64], d: [usize; 4]) -> Tensor {
    Tensor::from_vec(v.to_vec(), d.to_vec(), &Device::Cpu).unwrap()
}

fn flat(t: &Tensor) -> Vec<f64> {
    t.to_dtype(DType::F64).unwrap().flatten_all().unwrap().to_vec1().unwrap()
}

/// (x dims, kernel, stride, padding, dilation).
type Case = ([usize; 4], [usize; 2], [usize; 2], [usize; 2], [usize; 2]);

const CASES: &[Case] = &[
    // (x dims, kernel, stride, padding, dilation)
    ([2, 3, 12, 10], [5, 5], [2, 2], [2, 2], [1, 1]),
    ([1, 2, 9, 9], [3, 3], [1, 1], [2, 2], [2, 2]),
    ([2, 2, 8, 11], [3, 4], [2, 1], [1, 0], [1, 2]),
    ([1, 1, 6, 6], [4, 4], [1, 1], [0, 0], [1, 1]),
];

#[test]
fn conv2d_matches_naive_and_finite_differences() {
    for (i, &(xd, k, stride, padding, dilation)) in CASES.iter().enumerate() {
        let c = Conv2dConfig { stride, padding, dilation };
        let wd = [3, xd[1], k[0], k[1]];
        let x = random(xd.iter().product(), 10 + i as u64);
        let w = random(wd.iter().product(), 20 + i as u64);
        let (want, yd) = naive_conv2d(&x, xd, &w, wd, &c);
        let xv = Var::from_tensor(&t(&x, xd)).unwrap();
        let wv = Var::from_tensor(&t(&w, wd)).unwrap();
        let y = conv2d(xv.as_tensor(), wv.as_tensor(), &c).unwrap();
        assert_eq!(y.dims(), yd.as_slice(), "case {i}");
        assert!(rel_err(&flat(&y), &want) < 1e-12, "case {i} forward");
        let f32 = |v: &[f64], d| t(v, d).to_dtype(DType::F32).unwrap();
        let y32 = conv2d(&f32(&x, xd), &f32(&w, wd), &c).unwrap();
        assert!(rel_err(&flat(&y32), &want) < 1e-5, "case {i} f32 forward");
        // L = Σ y · r: the gradient in one entry is the central difference (exact: L is linear).
        let r = random(yd.iter().product(), 30 + i as u64);
        let grads = y.mul(&t(&r, yd)).unwrap().sum_all().unwrap().backward().unwrap();
        let gx = flat(grads.get(xv.as_tensor()).unwrap());
        let gw = flat(grads.get(wv.as_tensor()).unwrap());
        let loss = |x: &[f64], w: &[f64]| -> f64 {
            let (y, _) = naive_conv2d(x, xd, w, wd, &c);
            y.iter().zip(&r).map(|(a, b)| a * b).sum()
        };
        let fd = |v: &[f64], j: usize, in_w: bool| {
            let (mut p, mut m) = (v.to_vec(), v.to_vec());
            p[j] += 1e-3;
            m[j] -= 1e-3;
            if in_w {
                (loss(&x, &p) - loss(&x, &m)) / 2e-3
            } else {
                (loss(&p, &w) - loss(&m, &w)) / 2e-3
            }
        };
        let fx: Vec<f64> = (0..x.len()).map(|j| fd(&x, j, false)).collect();
        let fw: Vec<f64> = (0..w.len()).map(|j| fd(&w, j, true)).collect();
        assert!(rel_err(&gx, &fx) < 1e-9, "case {i} input gradient");
        assert!(rel_err(&gw, &fw) < 1e-9, "case {i} weight gradient");
    }
}

#[test]
fn conv_transpose2d_matches_naive_and_finite_differences() {
    for (i, &(xd, k, stride, padding, dilation)) in CASES.iter().enumerate() {
        let c =
            ConvTranspose2dConfig { stride, padding, output_padding: [stride[0] - 1, 0], dilation };
        let wd = [xd[1], 2, k[0], k[1]];
        let x = random(xd.iter().product(), 40 + i as u64);
        let w = random(wd.iter().product(), 50 + i as u64);
        let (want, yd) = naive_conv_transpose2d(&x, xd, &w, wd, &c);
        let xv = Var::from_tensor(&t(&x, xd)).unwrap();
        let wv = Var::from_tensor(&t(&w, wd)).unwrap();
        let y = conv_transpose2d(xv.as_tensor(), wv.as_tensor(), &c).unwrap();
        assert_eq!(y.dims(), yd.as_slice(), "case {i}");
        assert!(rel_err(&flat(&y), &want) < 1e-12, "case {i} forward");
        let r = random(yd.iter().product(), 60 + i as u64);
        let grads = y.mul(&t(&r, yd)).unwrap().sum_all().unwrap().backward().unwrap();
        let gx = flat(grads.get(xv.as_tensor()).unwrap());
        let gw = flat(grads.get(wv.as_tensor()).unwrap());
        let loss = |x: &[f64], w: &[f64]| -> f64 {
            let (y, _) = naive_conv_transpose2d(x, xd, w, wd, &c);
            y.iter().zip(&r).map(|(a, b)| a * b).sum()
        };
        let fd = |v: &[f64], j: usize, in_w: bool| {
            let (mut p, mut m) = (v.to_vec(), v.to_vec());
            p[j] += 1e-3;
            m[j] -= 1e-3;
            if in_w {
                (loss(&x, &p) - loss(&x, &m)) / 2e-3
            } else {
                (loss(&p, &w) - loss(&m, &w)) / 2e-3
            }
        };
        let fx: Vec<f64> = (0..x.len()).map(|j| fd(&x, j, false)).collect();
        let fw: Vec<f64> = (0..w.len()).map(|j| fd(&w, j, true)).collect();
        assert!(rel_err(&gx, &fx) < 1e-9, "case {i} input gradient");
        assert!(rel_err(&gw, &fw) < 1e-9, "case {i} weight gradient");
    }
}

#[test]
fn conv2d_refuses_other_ranks() {
    let x = Tensor::zeros((1, 2, 4, 4, 4), DType::F32, &Device::Cpu).unwrap();
    let w = Tensor::zeros((3, 2, 3, 3), DType::F32, &Device::Cpu).unwrap();
    assert!(conv2d(&x, &w, &Conv2dConfig::default()).is_err());
}
