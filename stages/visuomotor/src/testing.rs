//! Test inputs shared by the crate's tests: seeded standard-normal tensors.

use candle_core::{DType, Device, Tensor};

/// A tensor of `shape` with N(0, 1) draws of the test stream `seed` (f32, on the CPU).
pub fn normal(shape: &[usize], seed: u64) -> Tensor {
    let n = shape.iter().product();
    let v = train::rng::normal(&mut train::rng::stream(seed, "test", 0), n, 0.0, 1.0);
    Tensor::from_vec(v, shape, &Device::Cpu).expect("a shape of its own size")
}

/// [`normal`] in f64 (for finite differences).
pub fn normal_f64(shape: &[usize], seed: u64) -> Tensor {
    normal(shape, seed).to_dtype(DType::F64).expect("a cast on the CPU")
}
