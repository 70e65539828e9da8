//! Shared helpers: seeded random arrays and conversions to candle tensors.

use crate::naive::Arr;
use candle_core::{DType, Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Uniform values in [-1, 1) from a seeded generator.
pub fn random(dims: [usize; 5], seed: u64) -> Arr {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data = (0..dims.iter().product::<usize>()).map(|_| rng.random_range(-1.0..1.0)).collect();
    Arr { dims, data }
}

pub fn tensor(a: &Arr, dtype: DType) -> Tensor {
    Tensor::from_vec(a.data.clone(), a.dims.to_vec(), &Device::Cpu)
        .and_then(|t| t.to_dtype(dtype))
        .expect("tensor from array")
}

pub fn values(t: &Tensor) -> Vec<f64> {
    t.to_dtype(DType::F64).and_then(|t| t.flatten_all()).and_then(|t| t.to_vec1()).expect("values")
}

/// Largest absolute difference relative to the largest magnitude of `b` (at least 1).
pub fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    let scale = b.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
}
