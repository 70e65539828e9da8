//! Benchmark of acceptance point 1: the overhead of a no-op re-run (everything cached) of a
//! 10-stage chain and of a 567-stage fan-out, through the real binary.
//!
//! ```text
//! cargo build --release --features test-stages --bin pipeline --example bench_noop
//! target/release/examples/bench_noop [--peers BIN_DIR] [--skip PEER:PIPELINE]... [--seed dvc:fan567]
//! ```
//!
//! With `--peers`, Snakemake and DVC (found in BIN_DIR, e.g. a venv's `bin`) run the same two
//! shapes in the same run (`bench_noop_peers.py`), and each gets its ratio to ours. DVC's first
//! run of the fan-out takes 15 minutes: `--seed dvc:fan567` reaches its cached state with `dvc
//! commit` instead (the no-op re-runs are timed, the first run is not), and `--skip
//! dvc:fan567` leaves that pipeline out.
//!
//! Prints one JSON object: per pipeline, the first (computing) run and the median and minimum
//! wall time of repeated no-op runs, in milliseconds.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

#[path = "common/shapes.rs"]
mod shapes;
use shapes::{chain, fan};

fn binary() -> PathBuf {
    let exe = std::env::current_exe().expect("current exe");
    // target/<profile>/examples/bench_noop → target/<profile>/pipeline
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    dir.join(format!("pipeline{}", std::env::consts::EXE_SUFFIX))
}

fn time_run(bin: &Path, dir: &Path, file: &str) -> f64 {
    let t = Instant::now();
    let status = Command::new(bin)
        .current_dir(dir)
        .args(["run", file, "-q"])
        .status()
        .expect("run pipeline");
    assert!(status.success(), "pipeline run {file} failed");
    t.elapsed().as_secs_f64() * 1000.0
}

fn bench(bin: &Path, name: &str, text: &str, repeats: usize) -> serde_json::Value {
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::write(dir.path().join("p.yaml"), text).expect("write pipeline");
    let first = time_run(bin, dir.path(), "p.yaml");
    let mut times: Vec<f64> = (0..repeats).map(|_| time_run(bin, dir.path(), "p.yaml")).collect();
    times.sort_by(f64::total_cmp);
    let stages = text.lines().filter(|l| l.starts_with("  ") && !l.starts_with("   ")).count();
    serde_json::json!({
        "pipeline": name,
        "stages": stages,
        "first_run_ms": first,
        "noop_median_ms": times[times.len() / 2],
        "noop_min_ms": times[0],
        "noop_max_ms": times[times.len() - 1],
        "repeats": repeats,
    })
}

/// Runs `bench_noop_peers.py` (Snakemake and DVC on the same shapes) with `passed` (its
/// `--skip` and `--seed` options) and adds, per peer and pipeline, its median no-op time over
/// ours.
fn peers(bin_dir: &str, passed: &[&str], ours: &[serde_json::Value]) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/bench_noop_peers.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(bin_dir)
        .args(passed)
        .output()
        .expect("run python3");
    assert!(out.status.success(), "peers failed: {}", String::from_utf8_lossy(&out.stderr));
    let mut peers: serde_json::Value = serde_json::from_slice(&out.stdout).expect("peers json");
    // Beside each peer's runs the script reports `versions`, `skipped` and `seeded`.
    for peer in ["snakemake", "dvc"] {
        for run in peers[peer].as_array_mut().expect("runs array") {
            let ours = ours.iter().find(|o| o["pipeline"] == run["pipeline"]).expect("same name");
            let ratio = run["noop_median_ms"].as_f64().unwrap_or(f64::NAN)
                / ours["noop_median_ms"].as_f64().unwrap_or(f64::NAN);
            run["noop_median_over_ours"] = serde_json::json!(ratio);
        }
    }
    peers
}

fn main() {
    let bin = binary();
    assert!(
        bin.exists(),
        "build the binary first: cargo build --release --features test-stages --bin pipeline ({})",
        bin.display()
    );
    let args: Vec<String> = std::env::args().skip(1).collect();
    let peer_dir = args.iter().position(|a| a == "--peers").and_then(|i| args.get(i + 1));
    let passed: Vec<&str> = args
        .windows(2)
        .filter(|w| w[0] == "--skip" || w[0] == "--seed")
        .flat_map(|w| [w[0].as_str(), w[1].as_str()])
        .collect();
    let results =
        vec![bench(&bin, "chain10", &chain(10), 20), bench(&bin, "fan567", &fan(567), 10)];
    let mut report = serde_json::json!({
        "bench": "noop",
        "binary": bin.display().to_string(),
        "results": results,
    });
    if let Some(dir) = peer_dir {
        report["peers"] = peers(dir, &passed, &results);
    }
    println!("{}", serde_json::to_string_pretty(&report).expect("json"));
}
