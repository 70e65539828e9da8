//! Seeded random sources. candle's CPU generator cannot be seeded, so every random number of a
//! model (initial weights, noise, batch order) comes from a ChaCha8 stream keyed by blake3 over
//! (stage seed, stream name, index). A stream per (purpose, iteration) makes every draw
//! derivable from the seed and the iteration alone, which is what makes resuming exact.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// The generator for stream `stream` (for example `"noise"` or `"init/generator.fc.weight"`)
/// at `index` (the iteration, or 0).
pub fn stream(seed: u64, stream: &str, index: u64) -> ChaCha8Rng {
    let mut h = blake3::Hasher::new();
    // The domain string predates this crate (the streams began in `gan`); every stored
    // checkpoint and sample depends on it, so it stays.
    h.update(b"pipeline/gan/rng/v1\0");
    h.update(&seed.to_le_bytes());
    h.update(stream.as_bytes());
    h.update(b"\0");
    h.update(&index.to_le_bytes());
    ChaCha8Rng::from_seed(*h.finalize().as_bytes())
}

/// `n` draws from N(mean, std²).
pub fn normal(rng: &mut ChaCha8Rng, n: usize, mean: f32, std: f32) -> Vec<f32> {
    let dist = Normal::new(mean, std).expect("a finite, non-negative std");
    (0..n).map(|_| dist.sample(rng)).collect()
}

/// `n` draws from U[-1, 1] (the generator's noise).
pub fn uniform_pm1(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.0f32..=1.0)).collect()
}

/// `batch` indices into a dataset of `len` items: distinct when `batch <= len` (a uniformly
/// random subset in random order), drawn with replacement when the batch is larger than the
/// dataset.
pub fn batch_indices(rng: &mut ChaCha8Rng, len: usize, batch: usize) -> Vec<usize> {
    if batch <= len {
        rand::seq::index::sample(rng, len, batch).into_vec()
    } else {
        (0..batch).map(|_| rng.random_range(0..len)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_keyed() {
        let a = uniform_pm1(&mut stream(1, "noise", 3), 8);
        let b = uniform_pm1(&mut stream(1, "noise", 3), 8);
        let c = uniform_pm1(&mut stream(1, "noise", 4), 8);
        let d = uniform_pm1(&mut stream(2, "noise", 3), 8);
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a, d);
        assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));
    }

    #[test]
    fn batches_without_and_with_replacement() {
        let mut r = stream(0, "batch", 0);
        let mut idx = batch_indices(&mut r, 10, 10);
        idx.sort_unstable();
        assert_eq!(idx, (0..10).collect::<Vec<_>>());
        let big = batch_indices(&mut r, 3, 50);
        assert_eq!(big.len(), 50);
        assert!(big.iter().all(|&i| i < 3));
    }

    #[test]
    fn normal_moments() {
        let v = normal(&mut stream(5, "init/x", 0), 20000, 1.0, 0.02);
        let mean = v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
        let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / v.len() as f64;
        assert!((mean - 1.0).abs() < 1e-3, "{mean}");
        assert!((var.sqrt() - 0.02).abs() < 1e-3, "{var}");
    }
}
