//! Crash safety, corruption and concurrency of the real `pipeline run` on one cache (issue 2,
//! acceptance 4): SIGKILL at random moments, then a plain rerun completes with a clean run's
//! digests and a clean `verify`; a flipped byte is reported, recomputed and reported by
//! `verify`; two concurrent runs both succeed and compute every key once.
//!
//! Self-contained: it drives the binary through `CARGO_BIN_EXE_pipeline` in temp dirs, with the
//! test-only stage kinds (`--features test-stages`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// A multi-stage pipeline of test kinds: two sources, sleeps so that kills land inside stage
/// runs, a join and a tail, and an `outputs:` file.
const PIPELINE: &str = "\
name: crash
seed: 3
stages:
  a:
    kind: constant
    with: { value: 1.5, rows: 20000 }
  b:
    kind: constant
    with: { value: 2.25, rows: 20000 }
  slow_a:
    kind: sleep
    inputs: { input: a.value }
    with: { ms: 40 }
  slow_b:
    kind: sleep
    inputs: { input: b.value }
    with: { ms: 60 }
  join:
    kind: add
    inputs: { a: slow_a.output, b: slow_b.output }
    with: { offset: 0.5 }
  tail:
    kind: sleep
    inputs: { input: join.sum }
    with: { ms: 40 }
  last:
    kind: add
    inputs: { a: tail.output, b: a.value }
outputs:
  last.sum: out/last.parquet
";

struct Project {
    dir: tempfile::TempDir,
}

impl Project {
    fn new() -> Project {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("p.yaml"), PIPELINE).unwrap();
        Project { dir }
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    fn cache(&self) -> PathBuf {
        self.path().join(".pipeline")
    }

    fn command(&self, args: &[&str]) -> Command {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_pipeline"));
        cmd.args(args).current_dir(self.path()).env_remove("PIPELINE_CACHE_DIR");
        cmd
    }

    fn spawn_run(&self) -> Child {
        self.command(&["run", "p.yaml", "--json", "-q"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }

    /// `pipeline run p.yaml --json`, which must succeed; returns its events.
    fn run_ok(&self) -> Vec<Value> {
        let out = self.command(&["run", "p.yaml", "--json", "-q"]).output().unwrap();
        assert_success(&out, "run");
        events(&out)
    }

    /// `pipeline verify --json`: whether it is clean, and the report.
    fn verify(&self) -> (bool, Value) {
        let out = self.command(&["verify", "--json"]).output().unwrap();
        let report: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
            panic!("verify printed no JSON ({e}): {}", String::from_utf8_lossy(&out.stderr))
        });
        let clean = report["clean"].as_bool().unwrap();
        assert_eq!(out.status.code(), Some(if clean { 0 } else { 1 }), "{report}");
        (clean, report)
    }

    fn object_path(&self, digest: &str) -> PathBuf {
        self.cache().join("objects").join(&digest[..2]).join(&digest[2..])
    }
}

fn assert_success(out: &Output, what: &str) {
    assert!(
        out.status.success(),
        "{what} failed with {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn events(out: &Output) -> Vec<Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not a JSON event ({e}): {l}")))
        .collect()
}

fn summary(events: &[Value]) -> &Value {
    let last = events.last().expect("no events");
    assert_eq!(last["event"], "summary", "the last event is the summary");
    assert_eq!(last["ok"], true, "{last}");
    last
}

/// Stage name → (status, outputs) from the summary.
fn stages(events: &[Value]) -> BTreeMap<String, (String, Value)> {
    summary(events)["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                s["name"].as_str().unwrap().to_string(),
                (s["status"].as_str().unwrap().to_string(), s["outputs"].clone()),
            )
        })
        .collect()
}

fn outputs(events: &[Value]) -> BTreeMap<String, Value> {
    stages(events).into_iter().map(|(name, (_, outputs))| (name, outputs)).collect()
}

fn statuses(events: &[Value]) -> BTreeMap<String, String> {
    stages(events).into_iter().map(|(name, (status, _))| (name, status)).collect()
}

fn flip_byte(path: &Path) {
    let mut bytes = std::fs::read(path).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= 0x20;
    std::fs::write(path, bytes).unwrap();
}

/// Kill moments, as fractions of a clean run's duration: fixed, spread, pseudo-random.
const KILL_AT: [f64; 3] = [0.12, 0.55, 0.3];

#[test]
fn sigkill_at_random_moments_then_rerun_matches_a_clean_run() {
    let clean = Project::new();
    let crashed = Project::new();
    let mut killed_mid_run = 0;
    // Each configuration has its own keys, so that its first kills land inside real work.
    for (config, set) in
        [&[][..], &["--set", "a.value=7"][..], &["--set", "b.value=-4"][..]].iter().enumerate()
    {
        let args: Vec<&str> =
            ["run", "p.yaml", "--json", "-q"].iter().chain(set.iter()).copied().collect();
        let start = Instant::now();
        let out = clean.command(&args).output().unwrap();
        let clean_seconds = start.elapsed().as_secs_f64();
        assert_success(&out, "clean run");
        let reference = events(&out);
        let reference_file = std::fs::read(clean.path().join("out/last.parquet")).unwrap();

        for (round, fraction) in KILL_AT.iter().enumerate() {
            let mut child =
                crashed.command(&args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
            std::thread::sleep(Duration::from_secs_f64(fraction * clean_seconds));
            if child.try_wait().unwrap().is_none() {
                killed_mid_run += 1;
            }
            let _ = child.kill(); // SIGKILL
            child.wait().unwrap();
            if !crashed.cache().exists() {
                continue; // killed before it opened the cache: nothing to check
            }
            let (ok, report) = crashed.verify();
            assert!(
                ok,
                "config {config}, kill {round}: the cache does not verify after SIGKILL: {report}"
            );
        }

        // The next run needs no flag, and gives the clean run's digests and bytes.
        let out = crashed.command(&args).output().unwrap();
        assert_success(&out, "rerun after kills");
        let rerun = events(&out);
        assert_eq!(outputs(&rerun), outputs(&reference), "config {config}");
        assert_eq!(std::fs::read(crashed.path().join("out/last.parquet")).unwrap(), reference_file);
        let (ok, report) = crashed.verify();
        assert!(ok, "{report}");
        let out = crashed.command(&args).output().unwrap();
        assert_success(&out, "third run");
        let st = statuses(&events(&out));
        assert!(st.values().all(|s| s == "cached"), "config {config}: {st:?}");
    }
    assert!(killed_mid_run > 0, "no run was ever killed before it finished");
}

#[test]
fn flipped_byte_is_reported_recomputed_and_verified() {
    let p = Project::new();
    let first = p.run_ok();
    let digests = outputs(&first);
    let last_sum = digests["last"]["sum"].as_str().unwrap().to_string();
    let a_value = digests["a"]["value"].as_str().unwrap().to_string();

    // 1. An output read for `outputs:` is corrupt: reported at read time, its stage recomputed.
    flip_byte(&p.object_path(&last_sum));
    let second = p.run_ok();
    let corrupt: Vec<&Value> = second.iter().filter(|e| e["event"] == "corrupt").collect();
    assert_eq!(corrupt.len(), 1, "{second:?}");
    assert_eq!(corrupt[0]["digest"], last_sum.as_str());
    assert_eq!(corrupt[0]["stage"], "last");
    assert_eq!(statuses(&second)["last"], "ran");
    assert_eq!(outputs(&second), digests, "recomputed bytes equal the originals");
    assert!(p.verify().0);

    // 2. An input read by a stage that must run is corrupt: its producer is recomputed.
    flip_byte(&p.object_path(&a_value));
    let out =
        p.command(&["run", "p.yaml", "--json", "-q", "--set", "last.offset=1"]).output().unwrap();
    assert_success(&out, "run --set last.offset=1");
    let third = events(&out);
    assert!(
        third.iter().any(|e| e["event"] == "corrupt" && e["digest"] == a_value.as_str()),
        "{third:?}"
    );
    let st = statuses(&third);
    assert_eq!((st["a"].as_str(), st["last"].as_str()), ("ran", "ran"), "{st:?}");
    assert_eq!(outputs(&third)["a"], digests["a"]);
    assert!(p.verify().0);

    // 3. `verify` reports a flipped byte (and discards the object), the next run recomputes it.
    flip_byte(&p.object_path(&last_sum));
    let (ok, report) = p.verify();
    assert!(!ok);
    let corrupt = report["report"]["corrupt"].as_array().unwrap();
    assert_eq!(corrupt.len(), 1, "{report}");
    assert_eq!(corrupt[0]["digest"], last_sum.as_str());
    let fourth = p.run_ok();
    assert_eq!(statuses(&fourth)["last"], "ran");
    assert_eq!(outputs(&fourth), digests);
    assert!(p.verify().0);
}

#[test]
fn two_concurrent_runs_compute_each_key_once() {
    let p = Project::new();
    let runs: Vec<Child> = (0..2).map(|_| p.spawn_run()).collect();
    let results: Vec<Vec<Value>> = runs
        .into_iter()
        .map(|child| {
            let out = child.wait_with_output().unwrap();
            assert_success(&out, "concurrent run");
            events(&out)
        })
        .collect();
    let (first, second) = (statuses(&results[0]), statuses(&results[1]));
    assert_eq!(first.len(), 7);
    for (stage, status) in &first {
        let mut pair = [status.as_str(), second[stage].as_str()];
        pair.sort();
        assert_eq!(pair, ["cached", "ran"], "stage {stage} must be computed exactly once");
    }
    assert_eq!(outputs(&results[0]), outputs(&results[1]));
    assert!(p.verify().0);
}
