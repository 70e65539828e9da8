//! Benchmark of `pipeline report`: the wall time of writing the report of a 10-stage chain and
//! of a 567-stage fan-out (the shapes of `bench_noop`, run once first), and of any pipeline
//! file given with `--file` against the cache of the current directory (for example the quick
//! pipeline after a real run), through the real binary.
//!
//! ```text
//! CARGO_PROFILE_DEV_OPT_LEVEL=3 cargo build --workspace --features test-stages --examples
//! target/debug/examples/bench_report [--file pipelines/quick.yaml] [--repeats N]
//! ```
//!
//! Prints one JSON object: per pipeline, the stages, the median, minimum and maximum wall time
//! of the report in milliseconds, and the report's size in bytes.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

#[path = "common/shapes.rs"]
mod shapes;
use shapes::{chain, fan};

fn binary() -> PathBuf {
    let exe = std::env::current_exe().expect("current exe");
    // target/<profile>/examples/bench_report → target/<profile>/pipeline
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    dir.join(format!("pipeline{}", std::env::consts::EXE_SUFFIX))
}

fn run(bin: &Path, dir: &Path, args: &[&str]) {
    let out = Command::new(bin).current_dir(dir).args(args).output().expect("run pipeline");
    assert!(
        out.status.success(),
        "pipeline {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Times `pipeline report FILE -o OUT` in `dir`, `repeats` times.
fn bench(bin: &Path, dir: &Path, name: &str, file: &str, repeats: usize) -> serde_json::Value {
    let out_dir = tempfile::tempdir().expect("temp dir");
    let out = out_dir.path().join("report.html");
    let out_text = out.to_str().expect("utf-8 temp path");
    let mut times: Vec<f64> = (0..repeats)
        .map(|_| {
            let t = Instant::now();
            run(bin, dir, &["report", file, "-o", out_text]);
            t.elapsed().as_secs_f64() * 1000.0
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let html = std::fs::read_to_string(&out).expect("the report");
    let stages = html.matches("<section class=\"card stage ").count();
    serde_json::json!({
        "pipeline": name,
        "stages": stages,
        "report_median_ms": times[times.len() / 2],
        "report_min_ms": times[0],
        "report_max_ms": times[times.len() - 1],
        "report_bytes": html.len(),
        "repeats": repeats,
    })
}

fn generated(bin: &Path, name: &str, text: &str, repeats: usize) -> serde_json::Value {
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::write(dir.path().join("p.yaml"), text).expect("write pipeline");
    run(bin, dir.path(), &["run", "p.yaml", "-q"]);
    bench(bin, dir.path(), name, "p.yaml", repeats)
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim().to_string()
}

fn main() {
    let bin = binary();
    assert!(
        bin.exists(),
        "build the binary first: cargo build --workspace --features test-stages --examples ({})",
        bin.display()
    );
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |flag: &str| {
        args.iter()
            .enumerate()
            .filter(|(_, a)| *a == flag)
            .filter_map(|(i, _)| args.get(i + 1).cloned())
            .collect::<Vec<_>>()
    };
    let repeats = value("--repeats").first().and_then(|r| r.parse().ok()).unwrap_or(5);
    let load_before = load_average();
    let mut results = vec![
        generated(&bin, "chain10", &chain(10), repeats),
        generated(&bin, "fan567", &fan(567), repeats),
    ];
    let cwd = std::env::current_dir().expect("current dir");
    for file in value("--file") {
        results.push(bench(&bin, &cwd, &file, &file, repeats));
    }
    let report = serde_json::json!({
        "binary": bin.display().to_string(),
        "load_average_before": load_before,
        "load_average_after": load_average(),
        "results": results,
    });
    println!("{}", serde_json::to_string_pretty(&report).expect("json"));
}
