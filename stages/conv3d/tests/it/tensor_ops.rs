//! The device path ([`conv3d::tensor_ops`]: gather + batched GEMM, the convolutions on CUDA),
//! run here on the CPU: forward against the naive loops, gradients against the CPU kernels'
//! (themselves checked against finite differences) and directionally against finite
//! differences, on every per-axis case and the GAN's cubic layers.

use crate::axes::{cases, config, tconfig};
use crate::blocks::check_directional;
use crate::naive::{self, Arr};
use crate::util::{random, rel_err, tensor, values};
use candle_core::{DType, Tensor, Var};
use conv3d::{tensor_ops, Conv3dConfig, ConvTranspose3dConfig};

type Op<'a> = &'a dyn Fn(&Tensor, &Tensor) -> Tensor;

/// Gradients in `x` and `w` of `Σ f(x, w) · r`.
fn gradients(f: Op, x: &Arr, w: &Arr, seed: u64) -> [Vec<f64>; 2] {
    let xv = Var::from_tensor(&tensor(x, DType::F64)).unwrap();
    let wv = Var::from_tensor(&tensor(w, DType::F64)).unwrap();
    let out = f(xv.as_tensor(), wv.as_tensor());
    let r = tensor(&random(out.dims().try_into().unwrap(), seed), DType::F64);
    let grads = out.mul(&r).unwrap().sum_all().unwrap().backward().unwrap();
    [xv.as_tensor(), wv.as_tensor()].map(|v| values(grads.get(v).unwrap()))
}

/// The device path against the CPU kernels on one case: values and gradients.
fn agree(ops: Op, cpu: Op, x: &Arr, w: &Arr, seed: u64, what: &str) {
    let got = ops(&tensor(x, DType::F64), &tensor(w, DType::F64));
    let want = cpu(&tensor(x, DType::F64), &tensor(w, DType::F64));
    assert_eq!(got.dims(), want.dims(), "{what}: shape");
    assert!(rel_err(&values(&got), &values(&want)) < 1e-12, "{what}: values");
    let [a, b] = gradients(ops, x, w, seed);
    let [a0, b0] = gradients(cpu, x, w, seed);
    assert!(rel_err(&a, &a0) < 1e-12, "{what}: input gradient {}", rel_err(&a, &a0));
    assert!(rel_err(&b, &b0) < 1e-12, "{what}: weight gradient {}", rel_err(&b, &b0));
    check_directional(ops, x, w, seed + 1);
    // f32, as training runs it.
    let got32 = ops(&tensor(x, DType::F32), &tensor(w, DType::F32));
    assert!(rel_err(&values(&got32), &values(&want)) < 1e-5, "{what}: f32");
}

#[test]
fn per_axis_convolutions_match_the_cpu_kernels() {
    for (i, (xdims, k, ax)) in cases().into_iter().enumerate() {
        let x = random(xdims, 2100 + i as u64);
        let w = random([3, xdims[1], k[0], k[1], k[2]], 2150 + i as u64);
        let want = naive::conv3d_axes(&x, &w, ax);
        let c = config(ax);
        let got = tensor_ops::conv3d_with(&tensor(&x, DType::F64), &tensor(&w, DType::F64), &c);
        assert!(rel_err(&values(&got.unwrap()), &want.data) < 1e-12, "case {i}: naive");
        let ops = |x: &Tensor, w: &Tensor| tensor_ops::conv3d_with(x, w, &c).unwrap();
        let cpu = |x: &Tensor, w: &Tensor| conv3d::conv3d_with(x, w, &c).unwrap();
        agree(&ops, &cpu, &x, &w, 2200 + i as u64, &format!("conv3d case {i} {ax:?}"));
    }
}

#[test]
fn per_axis_transposed_convolutions_match_the_cpu_kernels() {
    for (i, (xdims, k, ax)) in cases().into_iter().enumerate() {
        for q in 0..ax.stride[2].max(ax.dilation[2]) {
            let out_pad = [0, 0, q];
            let x = random(xdims, 2300 + i as u64);
            let w = random([xdims[1], 2, k[0], k[1], k[2]], 2350 + i as u64);
            let want = naive::conv_transpose3d_axes(&x, &w, ax, out_pad);
            let c = tconfig(ax, out_pad);
            let xt = tensor(&x, DType::F64);
            let got = tensor_ops::conv_transpose3d_with(&xt, &tensor(&w, DType::F64), &c);
            assert!(rel_err(&values(&got.unwrap()), &want.data) < 1e-12, "case {i} q{q}: naive");
            let ops = |x: &Tensor, w: &Tensor| tensor_ops::conv_transpose3d_with(x, w, &c).unwrap();
            let cpu = |x: &Tensor, w: &Tensor| conv3d::conv_transpose3d_with(x, w, &c).unwrap();
            let what = format!("conv_transpose3d case {i} q{q} {ax:?}");
            agree(&ops, &cpu, &x, &w, 2400 + i as u64, &what);
        }
    }
}

#[test]
fn gan_layers_match_the_cpu_kernels() {
    // Kernel 4, stride 2, padding 1 (the 3D-DCGAN's hidden layers) and the valid 4³ first and
    // last layers, at small widths.
    let cubic = |stride, padding| Conv3dConfig {
        stride: [stride; 3],
        padding: [padding; 3],
        dilation: [1; 3],
    };
    let x = random([2, 3, 8, 8, 8], 2500);
    let w = random([4, 3, 4, 4, 4], 2501);
    for (s, p) in [(2, 1), (1, 0)] {
        let c = cubic(s, p);
        let ops = |x: &Tensor, w: &Tensor| tensor_ops::conv3d_with(x, w, &c).unwrap();
        let cpu = |x: &Tensor, w: &Tensor| conv3d::conv3d_with(x, w, &c).unwrap();
        agree(&ops, &cpu, &x, &w, 2502, &format!("conv3d stride {s} padding {p}"));
    }
    let z = random([2, 4, 1, 1, 1], 2510);
    let wz = random([4, 3, 4, 4, 4], 2511);
    let xt = random([2, 4, 4, 4, 4], 2512);
    for (x, s, p) in [(&z, 1, 0), (&xt, 2, 1)] {
        let c = ConvTranspose3dConfig {
            stride: [s; 3],
            padding: [p; 3],
            output_padding: [0; 3],
            dilation: [1; 3],
        };
        let ops = |x: &Tensor, w: &Tensor| tensor_ops::conv_transpose3d_with(x, w, &c).unwrap();
        let cpu = |x: &Tensor, w: &Tensor| conv3d::conv_transpose3d_with(x, w, &c).unwrap();
        agree(&ops, &cpu, x, &wz, 2513, &format!("conv_transpose3d stride {s} padding {p}"));
    }
}

#[test]
fn the_device_path_refuses_what_the_cpu_path_refuses() {
    let x = tensor(&random([1, 2, 4, 4, 4], 1), DType::F32);
    let w = tensor(&random([3, 2, 3, 3, 3], 2), DType::F32);
    let err =
        tensor_ops::conv3d_with(&x, &w.to_dtype(DType::F64).unwrap(), &Conv3dConfig::default())
            .unwrap_err()
            .to_string();
    assert!(err.contains("unsupported dtypes"), "{err}");
    let wrong = tensor(&random([3, 5, 3, 3, 3], 3), DType::F32);
    let err =
        tensor_ops::conv3d_with(&x, &wrong, &Conv3dConfig::default()).unwrap_err().to_string();
    assert!(err.contains("channels"), "{err}");
}
