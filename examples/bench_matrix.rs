//! Benchmark of the sweeps issue: a 1,000-instance `matrix:` of a cheap kind (`constant`, 40 × 25
//! values over two axes), through the real binary: `check`, `dag`, the first run, and no-op
//! re-runs. With `--peers BIN_DIR` the same 1,000 jobs run in DVC (`matrix:`; `dvc repro` no-op
//! and `dvc dag`) and Snakemake (`expand`; `snakemake -n` dry run) in the same run
//! (`bench_matrix_peers.py`), each with its ratio to ours.
//!
//! ```text
//! cargo build --release --features test-stages --bin pipeline --example bench_matrix
//! target/release/examples/bench_matrix [--peers BIN_DIR] [--repeats N] [--seed dvc | --skip dvc]
//! ```
//!
//! DVC's first run of the 1,000 jobs takes over an hour: `--seed dvc` reaches its cached state
//! with `dvc commit` instead (its first run is not timed), and `--skip dvc` (or `snakemake`)
//! leaves that peer out.
//!
//! Prints one JSON object (milliseconds; median, min and max of the repeats).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

const A: usize = 40;
const B: usize = 25;

fn binary() -> PathBuf {
    let exe = std::env::current_exe().expect("current exe");
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    dir.join(format!("pipeline{}", std::env::consts::EXE_SUFFIX))
}

fn pipeline() -> String {
    let a: Vec<String> = (0..A).map(|i| i.to_string()).collect();
    let b: Vec<String> = (0..B).map(|i| i.to_string()).collect();
    format!(
        "name: sweep\nseed: 1\nstages:\n  c:\n    kind: constant\n    matrix: {{ a: [{}], b: [{}] }}\n    with: {{ value: \"${{matrix.a}}\", rows: 10 }}\n",
        a.join(", "),
        b.join(", ")
    )
}

fn timed(bin: &Path, dir: &Path, args: &[&str]) -> f64 {
    let t = Instant::now();
    let out = Command::new(bin).current_dir(dir).args(args).output().expect("run pipeline");
    assert!(
        out.status.success(),
        "pipeline {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    t.elapsed().as_secs_f64() * 1000.0
}

fn stats(mut times: Vec<f64>) -> serde_json::Value {
    times.sort_by(f64::total_cmp);
    serde_json::json!({
        "median_ms": times[times.len() / 2],
        "min_ms": times[0],
        "max_ms": times[times.len() - 1],
        "repeats": times.len(),
    })
}

fn main() {
    let bin = binary();
    assert!(bin.exists(), "build the binary first ({})", bin.display());
    let args: Vec<String> = std::env::args().skip(1).collect();
    let peer_dir = args.iter().position(|a| a == "--peers").and_then(|i| args.get(i + 1));
    let repeats: usize = args
        .iter()
        .position(|a| a == "--repeats")
        .and_then(|i| args.get(i + 1))
        .and_then(|r| r.parse().ok())
        .unwrap_or(10);
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::write(dir.path().join("p.yaml"), pipeline()).expect("write pipeline");
    let p = dir.path();
    let check = stats((0..repeats).map(|_| timed(&bin, p, &["check", "p.yaml"])).collect());
    let dag = stats((0..repeats).map(|_| timed(&bin, p, &["dag", "p.yaml"])).collect());
    let first = timed(&bin, p, &["run", "p.yaml", "-q"]);
    let noop = stats((0..repeats).map(|_| timed(&bin, p, &["run", "p.yaml", "-q"])).collect());
    let status = stats((0..repeats).map(|_| timed(&bin, p, &["status", "p.yaml"])).collect());
    let mut report = serde_json::json!({
        "bench": "matrix",
        "binary": bin.display().to_string(),
        "instances": A * B,
        "ours": { "check": check, "dag": dag, "first_run_ms": first, "noop_run": noop, "status": status },
    });
    if let Some(bin_dir) = peer_dir {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/bench_matrix_peers.py");
        let passed = args
            .windows(2)
            .filter(|w| w[0] == "--skip" || w[0] == "--seed")
            .flat_map(|w| [w[0].as_str(), w[1].as_str()]);
        let out = Command::new("python3")
            .arg(&script)
            .args([bin_dir.as_str(), &A.to_string(), &B.to_string(), &repeats.min(5).to_string()])
            .args(passed)
            .output()
            .expect("run python3");
        assert!(out.status.success(), "peers failed: {}", String::from_utf8_lossy(&out.stderr));
        let peers: serde_json::Value = serde_json::from_slice(&out.stdout).expect("peers json");
        let ratio = |peer: &str, what: &str, ours: &str| {
            peers[peer][what]["median_ms"].as_f64().unwrap_or(f64::NAN)
                / report["ours"][ours]["median_ms"].as_f64().unwrap_or(f64::NAN)
        };
        let ratios = serde_json::json!({
            "dvc_repro_noop_over_our_noop_run": ratio("dvc", "repro_noop", "noop_run"),
            "dvc_dag_over_our_dag": ratio("dvc", "dag", "dag"),
            "snakemake_dry_run_over_our_check": ratio("snakemake", "dry_run", "check"),
            "snakemake_dry_run_over_our_noop_run": ratio("snakemake", "dry_run", "noop_run"),
        });
        report["peers"] = peers;
        report["ratios"] = ratios;
    }
    println!("{}", serde_json::to_string_pretty(&report).expect("json"));
}
