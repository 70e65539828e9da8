//! One full training iteration (D step on 64 real + 64 generated objects, G step) of the
//! paper's model at 32³, timed, then the same in PyTorch (`bench_iter_torch.py`, oneDNN) with
//! the same thread count, side by side in one run. Prints one JSON object.
//!
//! ```text
//! RAYON_NUM_THREADS=2 cargo run --release -p gan --example bench_iter -- [iterations] [--no-torch] [--python PATH]
//! ```
//!
//! `--python` names the interpreter that has torch (default `python3`).
//!
//! The allocator is mimalloc with purging disabled (`MIMALLOC_PURGE_DELAY=-1`, set by
//! re-executing itself), as in the `pipeline` binary: candle allocates a fresh buffer per op,
//! and returning pages to the system after each one costs page faults on the next (an
//! iteration takes 11.5 s instead of 9.8 s with mimalloc's default delay).

use std::process::Command;
use std::time::Instant;

use gan::{Architecture, Dataset, TrainConfig, Trainer};
use rand::Rng;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[path = "../../../examples/common/cpu.rs"]
mod cpu;
use cpu::cpu_seconds;

#[path = "../../../examples/common/alloc.rs"]
mod alloc;

fn main() {
    alloc::reexec_without_purging();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let iterations: usize = args.iter().find_map(|a| a.parse().ok()).unwrap_or(3);
    let torch = !args.iter().any(|a| a == "--no-torch");
    let python = args
        .iter()
        .position(|a| a == "--python")
        .and_then(|i| args.get(i + 1))
        .map_or("python3", String::as_str);
    let threads = candle_core::utils::get_num_threads();
    rayon::ThreadPoolBuilder::new().num_threads(threads).build_global().ok();

    let arch = Architecture::paper();
    let r = arch.resolution;
    let mut rng = gan::rng::stream(0, "bench-data", 0);
    let values: Vec<f32> =
        (0..64 * r * r * r).map(|_| if rng.random_bool(0.1) { 1.0 } else { 0.0 }).collect();
    let data = Dataset::from_densities(r, values).expect("data");
    // The gate is open so that every iteration updates the discriminator, as PyTorch's does.
    let config = TrainConfig { d_accuracy_gate: f64::INFINITY, ..TrainConfig::default() };
    let mut trainer = Trainer::new(arch, 0, &config, gan::Device::Cpu).expect("model");
    trainer.train_step(&data, &config).expect("warm-up iteration");
    let mut wall = Vec::new();
    let cpu0 = cpu_seconds();
    for _ in 0..iterations {
        let t = Instant::now();
        let row = trainer.train_step(&data, &config).expect("iteration");
        assert!(row.d_updated);
        wall.push(t.elapsed().as_secs_f64());
    }
    let cpu = (cpu_seconds() - cpu0) / iterations as f64;
    let mean = wall.iter().sum::<f64>() / wall.len() as f64;
    let ours = serde_json::json!({
        "impl": "candle (pipeline gan)",
        "threads": threads,
        "iterations": iterations,
        "wall_s": wall,
        "mean_wall_s": mean,
        "cpu_s_per_iteration": cpu,
    });
    let mut out = serde_json::json!({ "bench": "full training iteration, paper model, batch 64, 32³", "candle": ours });
    if torch {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/bench_iter_torch.py");
        let res = Command::new(python)
            .arg(script)
            .arg(iterations.to_string())
            .arg(threads.to_string())
            .output();
        match res {
            Ok(o) if o.status.success() => {
                let text = String::from_utf8_lossy(&o.stdout);
                match serde_json::from_str::<serde_json::Value>(text.trim()) {
                    Ok(v) => {
                        let t = v["mean_wall_s"].as_f64().unwrap_or(f64::NAN);
                        out["torch"] = v;
                        out["ratio_candle_over_torch"] = serde_json::json!(mean / t);
                    }
                    Err(e) => out["torch_error"] = serde_json::json!(format!("{e}: {text}")),
                }
            }
            Ok(o) => {
                out["torch_error"] =
                    serde_json::json!(String::from_utf8_lossy(&o.stderr).to_string())
            }
            Err(e) => out["torch_error"] = serde_json::json!(e.to_string()),
        }
    }
    println!("{}", serde_json::to_string_pretty(&out).expect("json"));
}
