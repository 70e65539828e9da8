//! Benchmark of acceptance point 3 of the scale-out work: a fan-out on Slurm (submit-to-done
//! wall time and the load on the scheduler), push and pull through an S3 remote (many small
//! artifacts, one large one), and the no-op re-run with a remote configured, through the real
//! binary and on the real services the tests use: a one-node Slurm (`tests/services/slurm.sh`)
//! and moto's S3 server, both on 127.0.0.1, started here and stopped by pid when the bench
//! exits (`tests/it/services.rs`).
//!
//! ```text
//! CARGO_PROFILE_DEV_OPT_LEVEL=3 cargo build --workspace --features test-stages --examples --bin pipeline
//! target/debug/examples/bench_scale [--peers BIN_DIR] [--fan N] [--peer-fan N] [--repeats R]
//!     [--big BYTES] [--only slurm|s3|noop] [--peer-arrays]
//! ```
//!
//! With `--peers`, Snakemake with `snakemake-executor-plugin-slurm` and DVC with `dvc-s3` (found
//! in BIN_DIR, e.g. a venv's `bin`) do the same on the same services (`bench_scale_peers.py`),
//! and each gets its ratio to ours; `--peer-arrays` also runs Snakemake with job arrays
//! (`--slurm-array-jobs=all`; with plugin 2.8.0 its array tasks fail, see the script). The Slurm commands are called through logging wrappers
//! (first on `PATH`), so that the calls each tool makes (`sbatch`, `squeue`, …) are counted the
//! same way for both; the jobs Slurm ran are counted in its job-completion log.
//!
//! Prints one JSON object.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use serde_json::{json, Value};

// The shapes of every bench; this one uses the fan-out only.
#[allow(dead_code)]
#[path = "common/shapes.rs"]
mod shapes;
use shapes::fan;

// The tests' services, whole: the bench uses the start, the environment and the log of each.
#[allow(dead_code)]
#[path = "../tests/it/services.rs"]
mod services;

/// The Slurm commands either tool may call, wrapped to count the calls.
const SLURM_TOOLS: &[&str] = &["sbatch", "squeue", "scontrol", "sacct", "scancel", "srun"];

fn binary() -> PathBuf {
    let exe = std::env::current_exe().expect("current exe");
    // target/<profile>/examples/bench_scale → target/<profile>/pipeline
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    dir.join(format!("pipeline{}", std::env::consts::EXE_SUFFIX))
}

/// CPU seconds (user + system) of the children waited for so far.
fn children_cpu_s() -> f64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut u) };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
    s(u.ru_utime) + s(u.ru_stime)
}

/// Runs `cmd` to success; wall seconds and CPU seconds (its own and its children's).
fn timed(mut cmd: Command) -> (f64, f64) {
    let cpu = children_cpu_s();
    let t = Instant::now();
    let out = cmd.output().expect("run command");
    let wall = t.elapsed().as_secs_f64();
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (wall, children_cpu_s() - cpu)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The services of the bench and the wrappers that count the Slurm calls.
struct Bench {
    bin: PathBuf,
    slurm: &'static services::Slurm,
    s3: services::S3,
    wrappers: PathBuf,
    calls: PathBuf,
    _dir: tempfile::TempDir,
}

impl Bench {
    fn start() -> Bench {
        let dir = tempfile::tempdir().expect("temp dir");
        let slurm = services::slurm();
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        let s3 = services::S3::start(port);
        let wrappers = dir.path().join("bin");
        let calls = dir.path().join("calls.log");
        std::fs::create_dir(&wrappers).expect("wrapper dir");
        for tool in SLURM_TOOLS {
            // Snakemake's job step drops every SLURM_* variable before its `srun`, SLURM_CONF
            // too (a real cluster has /etc/slurm/slurm.conf); the wrapper sets it again.
            let script = format!(
                "#!/bin/sh\necho {tool} >> '{}'\nSLURM_CONF='{}' exec /usr/bin/{tool} \"$@\"\n",
                calls.display(),
                slurm.conf.display()
            );
            let path = wrappers.join(tool);
            std::fs::write(&path, script).expect("write wrapper");
            let mode = std::os::unix::fs::PermissionsExt::from_mode(0o755);
            std::fs::set_permissions(&path, mode).expect("chmod wrapper");
        }
        Bench { bin: binary(), slurm, s3, wrappers, calls, _dir: dir }
    }

    /// The environment of a process that uses the services: Slurm through the wrappers, S3.
    fn env(&self, c: &mut Command) {
        let path = std::env::var("PATH").unwrap_or_default();
        c.env("SLURM_CONF", &self.slurm.conf)
            .env("PATH", format!("{}:{path}", self.wrappers.display()));
        self.s3.env(c);
    }

    fn pipeline(&self, dir: &Path, args: &[&str]) -> Command {
        let mut c = Command::new(&self.bin);
        c.current_dir(dir).args(args);
        if args[0] == "run" {
            c.arg("-q");
        }
        self.env(&mut c);
        c
    }

    /// Calls per Slurm command so far, and the jobs (array tasks one by one) Slurm has ended.
    fn slurm_counts(&self) -> BTreeMap<String, u64> {
        let mut n: BTreeMap<String, u64> = SLURM_TOOLS.iter().map(|t| (t.to_string(), 0)).collect();
        for line in std::fs::read_to_string(&self.calls).unwrap_or_default().lines() {
            *n.entry(line.to_string()).or_default() += 1;
        }
        let done = self.slurm.conf.with_file_name("log/jobcomp.txt");
        let jobs = std::fs::read_to_string(done).unwrap_or_default().lines().count();
        n.insert("jobs_ended".into(), jobs as u64);
        n
    }

    /// The counts of `f`'s Slurm use.
    fn counting_slurm(&self, f: impl FnOnce()) -> BTreeMap<String, u64> {
        let before = self.slurm_counts();
        f();
        let after = self.slurm_counts();
        after
            .into_iter()
            .map(|(k, v)| (k.clone(), v - before.get(&k).copied().unwrap_or(0)))
            .collect()
    }

    /// Requests the S3 server has answered so far (one log line each).
    fn s3_requests(&self) -> usize {
        self.s3.log().lines().filter(|l| l.contains(" HTTP/1.1\" ")).count()
    }

    /// Empties the S3 server (every bucket) and makes the bucket `bench`; the remote in it.
    fn fresh_bucket(&self) -> String {
        let (status, _) =
            services::http(self.s3.port, "POST", "/moto-api/reset", b"").expect("reset moto");
        assert_eq!(status, 200, "moto reset");
        self.s3.bucket("bench")
    }
}

/// (a) The fan-out of `n` stages on Slurm, `repeats` times from an empty cache.
fn slurm_fan(b: &Bench, n: usize, repeats: usize) -> Value {
    let mut runs = Vec::new();
    for _ in 0..repeats {
        let dir = tempfile::tempdir().expect("temp dir");
        std::fs::write(dir.path().join("p.yaml"), fan(n)).expect("write pipeline");
        let mut t = (0.0, 0.0);
        let calls = b.counting_slurm(|| {
            t = timed(b.pipeline(dir.path(), &["run", "p.yaml", "--executor", "slurm"]))
        });
        runs.push(json!({ "wall_s": t.0, "controller_cpu_s": t.1, "calls": calls }));
    }
    let wall = median(runs.iter().map(|r| r["wall_s"].as_f64().unwrap()).collect());
    let cpu = median(runs.iter().map(|r| r["controller_cpu_s"].as_f64().unwrap()).collect());
    json!({ "stages": n, "wall_s_median": wall, "controller_cpu_s_median": cpu, "runs": runs })
}

/// One push or pull: wall and CPU seconds, and the requests the S3 server answered.
fn transfer(b: &Bench, cmd: Command) -> Value {
    let requests = b.s3_requests();
    let (wall, cpu) = timed(cmd);
    json!({ "wall_s": wall, "cpu_s": cpu, "requests": b.s3_requests() - requests })
}

/// Medians of `runs` (each from [`transfer`]), with the runs.
fn summary(runs: Vec<Value>) -> Value {
    let m = |k: &str| median(runs.iter().map(|r| r[k].as_f64().unwrap()).collect());
    json!({ "wall_s_median": m("wall_s"), "cpu_s_median": m("cpu_s"), "requests_median": m("requests"), "runs": runs })
}

/// (b) `pipeline push` of `text`'s results into an empty bucket, then `pipeline pull` into an
/// empty cache, `repeats` times.
fn push_pull(b: &Bench, text: &str, repeats: usize) -> Value {
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::write(dir.path().join("p.yaml"), text).expect("write pipeline");
    let mut run = b.pipeline(dir.path(), &["run", "p.yaml"]);
    run.env_remove("PIPELINE_REMOTE");
    timed(run);
    let (mut push, mut pull) = (Vec::new(), Vec::new());
    for _ in 0..repeats {
        let remote = b.fresh_bucket();
        push.push(transfer(b, b.pipeline(dir.path(), &["push", "p.yaml", "--remote", &remote])));
        let fresh = dir.path().join("pulled");
        let cache = fresh.to_str().expect("utf-8 path");
        let args = ["pull", "p.yaml", "--remote", &remote, "--cache-dir", cache];
        pull.push(transfer(b, b.pipeline(dir.path(), &args)));
        std::fs::remove_dir_all(&fresh).expect("remove the pulled cache");
    }
    b.fresh_bucket();
    json!({ "push": summary(push), "pull": summary(pull) })
}

/// (c) No-op re-runs of the fan-out with everything in the local cache: with a remote
/// configured (and the requests it got), then without one.
fn noop(b: &Bench, n: usize, repeats: usize) -> Value {
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::write(dir.path().join("p.yaml"), fan(n)).expect("write pipeline");
    let remote = b.fresh_bucket();
    let with = ["run", "p.yaml", "--remote", &remote];
    timed(b.pipeline(dir.path(), &with));
    let requests = b.s3_requests();
    let ms = |args: &[&str]| -> Vec<f64> {
        (0..repeats).map(|_| timed(b.pipeline(dir.path(), args)).0 * 1000.0).collect()
    };
    let remote_ms = ms(&with);
    let remote_requests = b.s3_requests() - requests;
    let local_ms = ms(&["run", "p.yaml"]);
    b.fresh_bucket();
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    json!({
        "stages": n,
        "repeats": repeats,
        "with_remote_median_ms": median(remote_ms.clone()),
        "with_remote_min_ms": min(&remote_ms),
        "with_remote_requests": remote_requests,
        "without_remote_median_ms": median(local_ms.clone()),
        "without_remote_min_ms": min(&local_ms),
    })
}

/// Runs `bench_scale_peers.py` with `args` in the services' environment; its JSON.
fn peer_script(b: &Bench, args: &[&str]) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/bench_scale_peers.py");
    let mut c = Command::new("python3");
    c.arg(&script).args(args).env("BENCH_SCALE_S3_LOG", &b.s3.log);
    b.env(&mut c);
    let out = c.output().expect("run python3");
    assert!(out.status.success(), "peers failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("peers json")
}

/// `peer[k] / ours[k]` for each `k`.
fn ratios(peer: &Value, ours: &Value, keys: &[&str]) -> Value {
    let r =
        |k: &&str| (k.to_string(), json!(peer[*k].as_f64().unwrap() / ours[*k].as_f64().unwrap()));
    Value::Object(keys.iter().map(r).collect())
}

struct Args {
    peers: Option<String>,
    fan: usize,
    peer_fan: usize,
    repeats: usize,
    big: u64,
    only: Option<String>,
    peer_arrays: bool,
}

fn args() -> Args {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let get =
        |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned();
    let fan = get("--fan").map_or(567, |v| v.parse().expect("--fan N"));
    Args {
        peers: get("--peers"),
        fan,
        peer_fan: get("--peer-fan").map_or(fan, |v| v.parse().expect("--peer-fan N")),
        repeats: get("--repeats").map_or(3, |v| v.parse().expect("--repeats R")),
        big: get("--big").map_or(1 << 30, |v| v.parse().expect("--big BYTES")),
        only: get("--only"),
        peer_arrays: args.iter().any(|a| a == "--peer-arrays"),
    }
}

fn main() {
    let a = args();
    let bin = binary();
    assert!(
        bin.exists(),
        "build the binary first: CARGO_PROFILE_DEV_OPT_LEVEL=3 cargo build --workspace --features test-stages --examples --bin pipeline ({})",
        bin.display()
    );
    let b = Bench::start();
    let part = |name: &str| a.only.as_deref().is_none_or(|o| o == name);
    let mut report = json!({ "bench": "scale", "binary": bin.display().to_string(), "fan": a.fan });
    if part("slurm") {
        let ours = slurm_fan(&b, a.fan, a.repeats);
        let mut slurm = json!({ "ours": ours });
        if let Some(dir) = &a.peers {
            let n = a.peer_fan.to_string();
            if a.peer_fan != a.fan {
                slurm["ours_at_peer_fan"] = slurm_fan(&b, a.peer_fan, a.repeats);
            }
            let at = if a.peer_fan != a.fan { "ours_at_peer_fan" } else { "ours" };
            let modes = [("snakemake", None), ("snakemake_arrays", Some("--arrays"))];
            for (name, extra) in modes.into_iter().take(if a.peer_arrays { 2 } else { 1 }) {
                let mut peer = Value::Null;
                let args: Vec<&str> =
                    ["slurm", dir.as_str(), &n].into_iter().chain(extra).collect();
                let calls = b.counting_slurm(|| peer = peer_script(&b, &args));
                peer["calls"] = json!(calls);
                // A run that failed (`failed`: the end of its output) has no ratio.
                if let Some(wall) = peer["wall_s"].as_f64() {
                    let ours = slurm[at]["wall_s_median"].as_f64().unwrap();
                    peer["wall_s_over_ours"] = json!(wall / ours);
                }
                slurm[name] = peer;
            }
        }
        report["slurm"] = slurm;
    }
    if part("s3") {
        let big = format!(
            "name: big\nseed: 1\nstages:\n  big: {{ kind: noise, with: {{ bytes: {} }} }}\n",
            a.big
        );
        let mut s3 = json!({
            "ours": { "small": push_pull(&b, &fan(a.fan), a.repeats), "big": push_pull(&b, &big, a.repeats.min(2)) },
            "big_bytes": a.big,
        });
        if let Some(dir) = &a.peers {
            let endpoint = format!("http://127.0.0.1:{}", b.s3.port);
            let (n, bytes, reps) = (a.fan.to_string(), a.big.to_string(), a.repeats.to_string());
            let mut dvc = peer_script(&b, &["s3", dir, &endpoint, &n, &bytes, &reps]);
            for size in ["small", "big"] {
                for op in ["push", "pull"] {
                    let keys = ["wall_s_median", "cpu_s_median", "requests_median"];
                    dvc[size][op]["over_ours"] =
                        ratios(&dvc[size][op], &s3["ours"][size][op], &keys);
                }
            }
            s3["dvc"] = dvc;
        }
        report["s3"] = s3;
    }
    if part("noop") {
        report["noop"] = noop(&b, a.fan, 10);
    }
    println!("{}", serde_json::to_string_pretty(&report).expect("json"));
}
