//! The cost of one `pg_finetune` iteration per variant, relative to constant weights (issue
//! #13): the quick pipeline's GAN (32³, widths 32-16-8 / 8-16-32, z 32, batch 16) trained
//! `pretrain` plain iterations on the CSG prior, then for each variant `warmup` untimed and
//! `iterations` timed finetune iterations from that checkpoint, with the grasp quality (10 grasps,
//! as in the pipelines) unless `quality=occupancy`. The variants run interleaved, `rounds` times,
//! so that load from other processes spreads over all of them; the median per round is reported,
//! relative to the constant-weight finetune (the control) and to a plain `train_gan` step (no
//! quality computed). With the grasp quality a `grasps40` row scores 40 grasps per object.
//! Prints one JSON object. A benchmark, run on purpose, never in tests.
//!
//! ```text
//! cargo run --release -p stages --example bench_pg_variants -- iterations=5 rounds=3
//! ```

use std::collections::BTreeMap;
use std::time::Instant;

use gan::{
    Architecture, DLoss, DUpdate, Dataset, Objective, PgOptions, PgState, QualityMode, Scored,
    SurrogateConfig, SurrogateOptions, SurrogateUse, TrainConfig, Trainer, Weights,
};
use geometry::csg::{objects, CsgConfig};
use geometry::Grid;
use stages::gan::quality::Quality;

fn arg<T: std::str::FromStr>(args: &BTreeMap<String, String>, key: &str, default: T) -> T {
    args.get(key)
        .map(|v| v.parse().ok().unwrap_or_else(|| panic!("bad {key}={v}")))
        .unwrap_or(default)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn main() {
    let args: BTreeMap<String, String> = std::env::args()
        .skip(1)
        .filter_map(|a| a.split_once('=').map(|(k, v)| (k.to_owned(), v.to_owned())))
        .collect();
    let pretrain: u64 = arg(&args, "pretrain", 100);
    let warmup: usize = arg(&args, "warmup", 1);
    let iterations: usize = arg(&args, "iterations", 5);
    let rounds: usize = arg(&args, "rounds", 3);
    let seed: u64 = arg(&args, "seed", 7);
    let quality_kind: String = arg(&args, "quality", "grasp".to_string());
    let res = 32;
    let ids: Vec<u32> = (0..256).collect();
    let values: Vec<f32> = objects(&CsgConfig::default(), seed, &ids)
        .iter()
        .flat_map(|g| g.as_slice().iter().map(|&b| b as u8 as f32))
        .collect();
    let data = Dataset::from_densities(res, values).expect("data");
    let arch = Architecture {
        resolution: res,
        z_dim: 32,
        g_widths: vec![32, 16, 8],
        d_widths: vec![8, 16, 32],
        mbd_kernels: 16,
        mbd_kernel_dim: 4,
        d_first_batch_norm: false,
    };
    let config =
        TrainConfig { batch_size: 16, lr_g: 0.001, lr_d: 0.0002, ..TrainConfig::default() };
    let mut t = Trainer::new(arch, seed, &config, gan::Device::Cpu).expect("model");
    for _ in 0..pretrain {
        t.train_step(&data, &config).expect("pretrain");
    }
    let ck = t.checkpoint().expect("checkpoint");
    let quality_of = |grasps: Option<u32>| -> Quality {
        let mut q = serde_json::json!({ "kind": quality_kind });
        if let Some(g) = grasps {
            q["grasp"] = serde_json::json!({ "grasps": g });
        }
        serde_json::from_value(q).expect("quality kind: occupancy, components or grasp")
    };
    let base = PgOptions { objective: Objective::Minimize, ..PgOptions::default() };
    let surrogate = |use_| SurrogateOptions { config: SurrogateConfig::default(), use_, warmup: 0 };
    // (name, options, grasps per object in the PG quality: None keeps the quality's default).
    let mut variants: Vec<(&str, PgOptions, Option<u32>)> = vec![
        ("constant", PgOptions { weights: Weights::Constant, ..base.clone() }, None),
        ("paper", base.clone(), None),
        ("shuffled", PgOptions { weights: Weights::Shuffled, ..base.clone() }, None),
        ("rank", PgOptions { weights: Weights::Rank, ..base.clone() }, None),
        (
            "exponential",
            PgOptions { weights: Weights::Exponential { beta: 1.0 }, ..base.clone() },
            None,
        ),
        (
            "advantage",
            PgOptions { weights: Weights::Advantage { decay: 0.9 }, ..base.clone() },
            None,
        ),
        ("gated", PgOptions { d_update: DUpdate::Gated, ..base.clone() }, None),
        ("weighted_d", PgOptions { discriminator: DLoss::Weighted, ..base.clone() }, None),
        ("importance_d", PgOptions { discriminator: DLoss::Importance, ..base.clone() }, None),
        ("eval_mode", PgOptions { quality_mode: QualityMode::Eval, ..base.clone() }, None),
        (
            "surrogate_blend",
            PgOptions {
                surrogate: Some(surrogate(SurrogateUse::Blend { lambda: 0.5 })),
                ..base.clone()
            },
            None,
        ),
    ];
    if quality_kind == "grasp" {
        variants.push(("grasps40", base, Some(40)));
    }
    // Plain GAN training (`train_gan`'s step: no quality at all) is timed as one more row.
    let mut seconds: Vec<Vec<f64>> = vec![Vec::new(); variants.len() + 1];
    for _ in 0..rounds {
        for (k, (_, opts, grasps)) in variants.iter().enumerate() {
            let quality = quality_of(*grasps);
            let score = |s: Scored, v: &[f32]| -> f64 {
                let grid = Grid::from_vec(res, v.to_vec()).expect("grid");
                let key = if s.real { seed ^ 1 } else { seed };
                quality.evaluate(&grid, key, (s.iteration * 16 + s.index as u64) as u32)
            };
            let mut t = Trainer::from_checkpoint(&ck, seed, &config, gan::Device::Cpu).unwrap();
            let mut state = PgState::new(opts, res, seed, &gan::Device::Cpu).unwrap();
            for _ in 0..warmup {
                t.pg_step(&data, &config, opts, &mut state, &score).unwrap();
            }
            let start = Instant::now();
            for _ in 0..iterations {
                t.pg_step(&data, &config, opts, &mut state, &score).unwrap();
            }
            seconds[k].push(start.elapsed().as_secs_f64() / iterations as f64);
        }
        let mut t = Trainer::from_checkpoint(&ck, seed, &config, gan::Device::Cpu).unwrap();
        for _ in 0..warmup {
            t.train_step(&data, &config).unwrap();
        }
        let start = Instant::now();
        for _ in 0..iterations {
            t.train_step(&data, &config).unwrap();
        }
        seconds[variants.len()].push(start.elapsed().as_secs_f64() / iterations as f64);
    }
    let mut names: Vec<&str> = variants.iter().map(|v| v.0).collect();
    names.push("train_gan_step");
    let constant = median(seconds[0].clone());
    let plain = median(seconds[variants.len()].clone());
    let rows: Vec<serde_json::Value> = names
        .iter()
        .zip(&seconds)
        .map(|(name, s)| {
            let m = median(s.clone());
            serde_json::json!({
                "variant": name,
                "seconds_per_iteration": m,
                "relative_to_constant": m / constant,
                "relative_to_train_gan_step": m / plain,
                "rounds": s,
            })
        })
        .collect();
    let cpu = std::fs::read_to_string("/proc/cpuinfo").ok().and_then(|c| {
        c.lines().find_map(|l| {
            Some(l.strip_prefix("model name")?.trim_start_matches([' ', '\t', ':']).to_owned())
        })
    });
    println!(
        "{}",
        serde_json::json!({
            "bench": "pg_variants",
            "cpu": cpu,
            "debug_assertions": cfg!(debug_assertions),
            "quality": quality_kind,
            "batch": 16,
            "resolution": res,
            "pretrain": pretrain,
            "iterations": iterations,
            "rounds": rounds,
            "threads": rayon::current_num_threads(),
            "variants": rows,
        })
    );
}
