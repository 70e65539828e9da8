//! Frames per second of `push_sim` against pybullet rendering a KUKA iiwa and 3 objects at 64×64
//! with its TinyRenderer (`bench_push_sim_pybullet.py`, run as a subprocess in the same run):
//! `cargo run --release -p video --example bench_push_sim -- [SEQUENCES] [PYTHON]`.
//!
//! Our side simulates SEQUENCES (default 40) sequences of 30 frames (physics, policy, rendering
//! at 4× and downsampling, noise) on a 1-thread and a 2-thread rayon pool; the peer runs 600
//! frames of 10 physics steps each in one process (pybullet is single-threaded). Prints one JSON
//! object: frames per CPU second and per wall second on both sides, and the per-core ratio.

use std::process::Command;
use std::time::Instant;

use video::sim::{simulate, simulate_many, SimConfig};

#[path = "../../../examples/common/cpu.rs"]
mod cpu;
use cpu::cpu_seconds;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let sequences: u32 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(40);
    let python = args.get(2).cloned().unwrap_or_else(|| "python3".to_string());
    let config = SimConfig::default();
    let ids: Vec<u32> = (0..sequences).collect();
    // Warm-up.
    let _ = simulate(&config, 0, 999);
    let mut ours = serde_json::Map::new();
    for threads in [1usize, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let (c0, t0) = (cpu_seconds(), Instant::now());
        let frames = pool.install(|| simulate_many(&config, 1, &ids));
        let (cpu, wall) = (cpu_seconds() - c0, t0.elapsed().as_secs_f64());
        let n: usize = frames.iter().map(Vec::len).sum();
        ours.insert(
            format!("threads_{threads}"),
            serde_json::json!({ "frames": n, "frames_per_s": n as f64 / wall, "frames_per_cpu_s": n as f64 / cpu }),
        );
    }
    // One sequence timed phase by phase is not possible from outside; the render-only rate of
    // the peer is reported beside its full rate instead.
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/bench_push_sim_pybullet.py");
    let peer = Command::new(&python)
        .args([script, "--frames", "600"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| {
            let text = String::from_utf8_lossy(&o.stdout).to_string();
            text.lines()
                .find(|l| l.starts_with('{'))
                .and_then(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        });
    let ours_cpu = ours["threads_1"]["frames_per_cpu_s"].as_f64().unwrap_or(f64::NAN);
    let peer_cpu = peer.as_ref().and_then(|p| p["frames_per_cpu_s"].as_f64()).unwrap_or(f64::NAN);
    println!(
        "{}",
        serde_json::json!({
            "bench": "push_sim",
            "resolution": config.resolution,
            "supersample": config.supersample,
            "substeps": config.substeps,
            "length": config.length,
            "sequences": sequences,
            "ours": ours,
            "peer": peer,
            "ratio_per_core": ours_cpu / peer_cpu,
        })
    );
}
