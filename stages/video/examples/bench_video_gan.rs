//! One training iteration (`VideoTrainer::train_step_on`: G forward, D step on the real and the
//! detached predicted future, weight clipping, G step) of the single-frame DNA GAN and of the
//! multi-frame CDNA GAN, timed, against the same architecture and iteration in PyTorch
//! (`bench_video_gan_torch.py`) on the same thread count, side by side in one run
//! (`specs/video.md`: "≤ 1.0× its time"). Prints one JSON object.
//!
//! ```text
//! cargo run --release -p video --example bench_video_gan -- [MODEL] [WIDTH] [BATCH] [ITERS] [PYTHON] [--threads 1,2]
//! cargo run --release -p video --example bench_video_gan -- single_dna:0.25:16:8,multi_cdna:0.125:8:6 [PYTHON] [--threads 1,2]
//! ```
//!
//! MODEL is `single_dna` or `multi_cdna` (default `single_dna 0.25 16 5 python3`); the second
//! form is a comma-separated list of `MODEL:WIDTH:BATCH:ITERS` configurations. `--threads`
//! lists thread counts (default: rayon's current count, i.e. `RAYON_NUM_THREADS`). Every
//! configuration runs at every thread count, ours in a child process of this example with
//! `RAYON_NUM_THREADS` set (so candle's GEMM and the convolutions' rayon pool both see it), then
//! PyTorch with `torch.set_num_threads` of the same count and one inter-op thread. Each side
//! builds its model at `Architecture { width, ..Architecture::spec(model) }` with
//! `TrainConfig::spec(model)`, makes a fixed pseudo-random batch of clips in [−1, 1], runs 2
//! warm-up iterations, then ITERS timed ones; reported are the median and mean wall seconds per
//! iteration, CPU seconds per iteration (/proc/self/stat), our generator and discriminator
//! losses of every timed iteration (to check that a speed-up keeps the numbers), the parameter
//! counts of both sides (they must be equal) and `ratio_ours_over_torch` of the medians (≤ 1.0:
//! at least as fast).
//!
//! Our side runs as the `pipeline` binary does: mimalloc with purging disabled
//! (`MIMALLOC_PURGE_DELAY=-1` in the child's environment), so that the fresh buffer candle
//! allocates for every op reuses committed memory instead of page-faulting it in again.

use std::process::Command;
use std::time::Instant;

use candle_core::{Device, Tensor};
use video::model::trainer::{TrainConfig, VideoTrainer};
use video::model::{Architecture, Clip, ModelKind};

/// Set in the child process that runs one configuration of our side.
const CHILD: &str = "BENCH_VIDEO_GAN_CHILD";
const WARMUP: usize = 2;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[path = "../../../examples/common/cpu.rs"]
mod cpu;
use cpu::cpu_seconds;

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

fn kind(name: &str) -> ModelKind {
    match name {
        "single_dna" => ModelKind::SingleDna,
        "multi_cdna" => ModelKind::MultiCdna,
        other => panic!("model {other:?}: want single_dna or multi_cdna"),
    }
}

/// Deterministic pseudo-random f32 values in [−1, 1) (splitmix-style hash of the index).
fn values(shape: &[usize], salt: u64) -> Tensor {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n as u64)
        .map(|i| {
            let x = (i + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt.wrapping_mul(0xD1B5);
            let x = (x ^ (x >> 31)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            (((x >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0) as f32
        })
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).expect("tensor")
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let m = s.len() / 2;
    if s.len() % 2 == 1 {
        s[m]
    } else {
        (s[m - 1] + s[m]) / 2.0
    }
}

/// Our side of one configuration, in this (child) process.
fn ours(model: &str, width: f64, batch: usize, iters: usize) -> serde_json::Value {
    let kind = kind(model);
    let arch = Architecture { width, ..Architecture::spec(kind) };
    let config = TrainConfig { batch_size: batch, ..TrainConfig::spec(kind) };
    let mut trainer = VideoTrainer::new(&arch, 0, config, Device::Cpu).expect("model");
    let count = |vars: &[(String, candle_core::Var)]| -> usize {
        vars.iter().map(|(_, v)| v.as_tensor().elem_count()).sum()
    };
    let g_params = count(trainer.model.generator_vars());
    let d_params = count(trainer.model.discriminator_vars());
    let t = kind.context() + kind.predicted();
    let clip = Clip {
        frames: values(&[batch, t, 3, 64, 64], 1),
        state_actions: values(&[batch, t, 10], 2),
    };
    for _ in 0..WARMUP {
        trainer.train_step_on(&clip).expect("warm-up iteration");
    }
    let mut wall = Vec::with_capacity(iters);
    let mut losses = Vec::with_capacity(iters);
    let cpu0 = cpu_seconds();
    for _ in 0..iters {
        let t0 = Instant::now();
        let row = trainer.train_step_on(&clip).expect("iteration");
        wall.push(t0.elapsed().as_secs_f64());
        losses.push([row.loss_g, row.loss_d.unwrap_or(f64::NAN)]);
    }
    let cpu = (cpu_seconds() - cpu0) / iters as f64;
    serde_json::json!({
        "impl": "candle (video::model::trainer)",
        "threads": rayon::current_num_threads(),
        "candle_threads": candle_core::utils::get_num_threads(),
        "iterations": iters,
        "warmup": WARMUP,
        "wall_s": wall,
        "median_s": median(&wall),
        "mean_s": wall.iter().sum::<f64>() / iters as f64,
        "cpu_s_per_iteration": cpu,
        "losses_g_d": losses,
        "generator_params": g_params,
        "discriminator_params": d_params,
    })
}

/// The last line of `stdout` that parses as a JSON object.
fn parse(stdout: &[u8]) -> Option<serde_json::Value> {
    String::from_utf8_lossy(stdout)
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l.trim()).ok())
        .filter(|v| v.is_object())
}

fn run(cmd: &mut Command) -> serde_json::Value {
    match cmd.output() {
        Ok(o) if o.status.success() => parse(&o.stdout).unwrap_or_else(|| {
            serde_json::json!({ "error": format!("no JSON: {}", String::from_utf8_lossy(&o.stdout)) })
        }),
        Ok(o) => serde_json::json!({
            "error": format!("exit {:?}: {}", o.status.code(), String::from_utf8_lossy(&o.stderr))
        }),
        Err(e) => serde_json::json!({ "error": e.to_string() }),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if std::env::var_os(CHILD).is_some() {
        let out = ours(
            &args[0],
            args[1].parse().expect("width"),
            args[2].parse().expect("batch"),
            args[3].parse().expect("iterations"),
        );
        println!("{out}");
        return;
    }
    let mut threads = vec![rayon::current_num_threads()];
    let mut positional = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "--threads" {
            let list = it.next().expect("--threads LIST");
            threads = list.split(',').map(|t| t.parse().expect("thread count")).collect();
        } else {
            positional.push(a.clone());
        }
    }
    // (model, width, batch, iterations) per configuration, then the Python.
    let (configs, python): (Vec<(String, f64, usize, usize)>, String) = match positional.first() {
        Some(list) if list.contains(':') => (
            list.split(',')
                .map(|c| {
                    let f: Vec<&str> = c.split(':').collect();
                    assert_eq!(f.len(), 4, "configuration {c:?}: want MODEL:WIDTH:BATCH:ITERS");
                    (
                        f[0].to_string(),
                        f[1].parse().expect("width"),
                        f[2].parse().expect("batch"),
                        f[3].parse().expect("iterations"),
                    )
                })
                .collect(),
            positional.get(1).cloned().unwrap_or_else(|| "python3".into()),
        ),
        _ => {
            let p = |i: usize, d: &str| positional.get(i).cloned().unwrap_or_else(|| d.into());
            (
                vec![(
                    p(0, "single_dna"),
                    p(1, "0.25").parse().expect("width"),
                    p(2, "16").parse().expect("batch"),
                    p(3, "5").parse().expect("iterations"),
                )],
                p(4, "python3"),
            )
        }
    };
    for (m, ..) in &configs {
        kind(m);
    }
    let exe = std::env::current_exe().expect("own path");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/bench_video_gan_torch.py");
    let mut results = Vec::new();
    for (model, width, batch, iters) in &configs {
        for &t in &threads {
            let load_before = loadavg();
            let ours = run(Command::new(&exe)
                .args([model.clone(), width.to_string(), batch.to_string(), iters.to_string()])
                .env(CHILD, "1")
                .env("MIMALLOC_PURGE_DELAY", "-1")
                .env("RAYON_NUM_THREADS", t.to_string()));
            let torch = run(Command::new(&python)
                .arg(script)
                .args([model.clone(), width.to_string(), batch.to_string(), iters.to_string()])
                .args(["--threads", &t.to_string(), "--warmup", &WARMUP.to_string()]));
            let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
            let params_equal = ours["generator_params"].is_u64()
                && ours["generator_params"] == torch["generator_params"]
                && ours["discriminator_params"] == torch["discriminator_params"];
            let entry = serde_json::json!({
                "model": model,
                "width": width,
                "batch": batch,
                "threads": t,
                "ours": ours,
                "torch": torch,
                "ratio_ours_over_torch": f(&ours, "median_s") / f(&torch, "median_s"),
                "ratio_mean_ours_over_torch": f(&ours, "mean_s") / f(&torch, "mean_s"),
                "ratio_cpu_ours_over_torch":
                    f(&ours, "cpu_s_per_iteration") / f(&torch, "cpu_s_per_iteration"),
                "params_equal": params_equal,
                "loadavg_before": load_before,
                "loadavg_after": loadavg(),
            });
            eprintln!("{entry}");
            results.push(entry);
        }
    }
    println!(
        "{}",
        serde_json::json!({
            "bench": "one training iteration (VideoTrainer::train_step_on) vs PyTorch, same architecture and threads",
            "frames": "64x64x3, f32, CPU",
            "python": python,
            "results": results,
        })
    );
}
