//! Train the GAN on the CSG prior with given settings and print, every `every` iterations, one
//! JSON line of what the samples look like: occupancy, the share of undecided voxels, components
//! (remeshed, as the `components` quality counts them), beside the same for the training data.
//! A tool for choosing the settings of `pipelines/quick.yaml`, not a test.
//!
//! ```text
//! cargo run --release -p stages --example tune_gan -- iterations=150 batch=16 lr_g=0.0025 \
//!     lr_d=1e-5 gate=0.8 z=32 g=32,16,8 d=8,16,32 count=512 every=25 seed=7 [train_mode=1]
//! ```

use std::collections::BTreeMap;

use gan::{Architecture, Dataset, TrainConfig, Trainer};
use geometry::components::mesh_components;
use geometry::csg::{objects, CsgConfig};
use geometry::remesh::{remesh, RemeshParams};
use geometry::Grid;
use rayon::prelude::*;

fn arg<T: std::str::FromStr>(args: &BTreeMap<String, String>, key: &str, default: T) -> T {
    args.get(key)
        .map(|v| v.parse().ok().unwrap_or_else(|| panic!("bad {key}={v}")))
        .unwrap_or(default)
}

fn widths(args: &BTreeMap<String, String>, key: &str, default: &str) -> Vec<usize> {
    args.get(key)
        .map(String::as_str)
        .unwrap_or(default)
        .split(',')
        .map(|w| w.parse().expect("width"))
        .collect()
}

/// Mean occupancy (> 0.5), mean share of voxels in (0.1, 0.9), mean and histogram of remeshed
/// components (0, 1, 2, 3+).
fn describe(values: &[f32], res: usize) -> serde_json::Value {
    let per = res * res * res;
    let rows: Vec<(f64, f64, usize)> = values
        .par_chunks(per)
        .map(|v| {
            let occ = v.iter().filter(|&&x| x > 0.5).count() as f64 / per as f64;
            let mid = v.iter().filter(|&&x| x > 0.1 && x < 0.9).count() as f64 / per as f64;
            let grid = Grid::from_vec(res, v.to_vec()).expect("grid");
            let comps = mesh_components(&remesh(&grid, &RemeshParams::default()));
            (occ, mid, comps)
        })
        .collect();
    let n = rows.len() as f64;
    let mut hist = [0usize; 4];
    for r in &rows {
        hist[r.2.min(3)] += 1;
    }
    serde_json::json!({
        "occupancy": rows.iter().map(|r| r.0).sum::<f64>() / n,
        "undecided": rows.iter().map(|r| r.1).sum::<f64>() / n,
        "components": rows.iter().map(|r| r.2 as f64).sum::<f64>() / n,
        "components_0_1_2_3plus": hist,
    })
}

fn main() {
    let args: BTreeMap<String, String> = std::env::args()
        .skip(1)
        .filter_map(|a| a.split_once('=').map(|(k, v)| (k.to_owned(), v.to_owned())))
        .collect();
    let iterations: u64 = arg(&args, "iterations", 150);
    let every: u64 = arg(&args, "every", 25);
    let count: u32 = arg(&args, "count", 512);
    let seed: u64 = arg(&args, "seed", 7);
    let samples: usize = arg(&args, "samples", 32);
    let config = TrainConfig {
        batch_size: arg(&args, "batch", 16),
        lr_g: arg(&args, "lr_g", 0.0025),
        lr_d: arg(&args, "lr_d", 1e-5),
        d_accuracy_gate: arg(&args, "gate", 0.8),
        ..TrainConfig::default()
    };
    let res: usize = 32;
    let ids: Vec<u32> = (0..count).collect();
    let grids = objects(&CsgConfig::default(), seed, &ids);
    let values: Vec<f32> = grids
        .iter()
        .flat_map(|g| g.as_slice().iter().map(|&b| if b { 1.0 } else { 0.0 }))
        .collect();
    println!("{}", serde_json::json!({ "data": describe(&values[..samples * res.pow(3)], res) }));
    let data = Dataset::from_densities(res, values).expect("data");
    let arch = Architecture {
        resolution: res,
        z_dim: arg(&args, "z", 32),
        g_widths: widths(&args, "g", "32,16,8"),
        d_widths: widths(&args, "d", "8,16,32"),
        mbd_kernels: arg(&args, "mbd_b", 16),
        mbd_kernel_dim: arg(&args, "mbd_c", 4),
        d_first_batch_norm: arg(&args, "d_bn", true),
    };
    let mut t = Trainer::new(arch, seed, &config, gan::Device::Cpu).expect("model");
    let start = std::time::Instant::now();
    let mut rows = Vec::new();
    while t.iteration < iterations {
        rows.push(t.train_step(&data, &config).expect("step"));
        if t.iteration.is_multiple_of(every) || t.iteration == iterations {
            let n = rows.len() as f64;
            let mean = |f: fn(&gan::LogRow) -> f64| rows.iter().map(f).sum::<f64>() / n;
            let updated = rows.iter().filter(|r| r.d_updated).count();
            let sampled = t.sample(samples, 16, seed).expect("sample");
            // The same noise through the generator in training mode (batch statistics).
            let z: Vec<f32> = (0..samples)
                .flat_map(|i| {
                    gan::rng::uniform_pm1(
                        &mut gan::rng::stream(seed, "sample", i as u64),
                        t.arch.z_dim,
                    )
                })
                .collect();
            let z = candle_core::Tensor::from_vec(
                z,
                (samples, t.arch.z_dim),
                &candle_core::Device::Cpu,
            )
            .expect("z");
            let train_mode: Vec<f32> = t
                .generator
                .forward(&z, gan::model::Mode::Train)
                .and_then(|x| x.flatten_all())
                .and_then(|x| x.to_vec1())
                .expect("train-mode samples");
            if let Some(path) = args.get("dump") {
                let bytes: Vec<u8> = sampled.iter().flat_map(|v| v.to_le_bytes()).collect();
                std::fs::write(format!("{path}-{}.f32", t.iteration), bytes).expect("dump");
            }
            println!(
                "{}",
                serde_json::json!({
                    "iteration": t.iteration,
                    "seconds": start.elapsed().as_secs_f64(),
                    "loss_d": mean(|r| r.loss_d), "loss_g": mean(|r| r.loss_g),
                    "d_real": mean(|r| r.d_real), "d_fake": mean(|r| r.d_fake),
                    "d_updates": updated,
                    "eval_samples": describe(&sampled, res),
                    "train_mode_samples": describe(&train_mode, res),
                })
            );
            rows.clear();
        }
    }
}
