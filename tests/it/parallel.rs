//! Concurrency on the event stream: independent stages overlap in time, `--jobs 1` serializes
//! them, the digests are the same either way; a failing stage stops only its dependents.

use std::collections::BTreeMap;

use serde_json::Value;

use crate::support::{command, Project};

const FAN: &str = "\
name: fan
stages:
  c: { kind: constant, with: { value: 3 } }
  s1: { kind: sleep, inputs: { input: c.value }, with: { ms: 300 } }
  s2: { kind: sleep, inputs: { input: c.value }, with: { ms: 301 } }
  s3: { kind: sleep, inputs: { input: c.value }, with: { ms: 302 } }
  total: { kind: sum, inputs: { x: s1.output, y: s2.output, z: s3.output } }
";

/// Stage → (started, finished) for stages that ran.
fn intervals(events: &[Value]) -> BTreeMap<String, (f64, f64)> {
    events
        .iter()
        .filter(|e| e["event"] == "finish" && e["status"] == "ran")
        .map(|e| {
            (
                e["stage"].as_str().unwrap().to_string(),
                (e["started"].as_f64().unwrap(), e["finished"].as_f64().unwrap()),
            )
        })
        .collect()
}

fn overlap(a: (f64, f64), b: (f64, f64)) -> bool {
    a.0 < b.1 && b.0 < a.1
}

#[test]
fn independent_stages_overlap_and_jobs_one_serializes() {
    let wide = Project::new();
    wide.file("p.yaml", FAN);
    let parallel = wide.run(&["run", "p.yaml", "--json", "--jobs", "3"]).ok();
    let t = intervals(&parallel.events());
    assert!(
        overlap(t["s1"], t["s2"]) && overlap(t["s2"], t["s3"]) && overlap(t["s1"], t["s3"]),
        "{t:?}"
    );
    // The sum starts after every input finished.
    for s in ["s1", "s2", "s3"] {
        assert!(t["total"].0 >= t[s].1, "{t:?}");
    }

    let narrow = Project::new();
    narrow.file("p.yaml", FAN);
    let serial = narrow.run(&["run", "p.yaml", "--json", "--jobs", "1"]).ok();
    let t = intervals(&serial.events());
    let names: Vec<&String> = t.keys().collect();
    for (i, a) in names.iter().enumerate() {
        for b in &names[i + 1..] {
            assert!(!overlap(t[*a], t[*b]), "{a} and {b} overlap with --jobs 1: {t:?}");
        }
    }
    assert_eq!(parallel.keys(), serial.keys());
    assert_eq!(parallel.outputs(), serial.outputs());
}

#[test]
fn a_failure_stops_only_its_dependents() {
    let p = Project::new();
    p.file(
        "p.yaml",
        "name: f
stages:
  c: { kind: constant }
  bad: { kind: fail, inputs: { input: c.value }, with: { message: out of cheese } }
  after: { kind: add, inputs: { a: bad.value } }
  later: { kind: sleep, inputs: { input: after.sum } }
  fine: { kind: add, inputs: { a: c.value } }
",
    );
    let r = p.run(&["run", "p.yaml", "--json"]);
    assert_eq!(r.code, 1, "{}", r.stderr);
    let s = r.statuses();
    assert_eq!(s["bad"], "failed");
    assert_eq!(s["after"], "skipped");
    assert_eq!(s["later"], "skipped");
    assert_eq!(s["fine"], "ran");
    assert_eq!(r.summary()["ok"], false);
    assert!(
        r.stderr.contains(
            "error: stage `bad` (kind `fail`) failed: the fail stage gave up: out of cheese"
        ),
        "{}",
        r.stderr
    );
    let failed = r.events().into_iter().find(|e| e["event"] == "failed").unwrap();
    assert_eq!(failed["chain"], serde_json::json!(["the fail stage gave up", "out of cheese"]));
    // The healthy branch is cached for next time; the failed stage is tried again.
    let again = p.run(&["run", "p.yaml", "--json"]);
    assert_eq!(again.code, 1);
    assert_eq!(again.statuses()["fine"], "cached");
    assert_eq!(again.statuses()["bad"], "failed");
}

#[test]
fn a_closed_stdout_is_not_a_crash() {
    let p = Project::new();
    p.file("p.yaml", FAN.replace("300", "20").as_str());
    let mut child = command(p.path())
        .args(["run", "p.yaml", "--json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    // And the work was done.
    let r = p.run(&["run", "p.yaml", "--json"]).ok();
    assert!(r.with_status("ran").is_empty());
}

#[test]
fn stages_with_one_key_run_once_per_run() {
    // s1 and s2 are the same computation (kind, parameters, input bytes): one runs, the other
    // waits for it and is a cache hit; with two workers nothing deadlocks on the key's lock.
    let p = Project::new();
    p.file(
        "p.yaml",
        "name: twins
stages:
  c: { kind: constant, with: { value: 3 } }
  s1: { kind: sleep, inputs: { input: c.value }, with: { ms: 200 } }
  s2: { kind: sleep, inputs: { input: c.value }, with: { ms: 200 } }
  total: { kind: sum, inputs: { x: s1.output, y: s2.output, z: c.value } }
",
    );
    let r = p.run(&["run", "p.yaml", "--json", "--jobs", "2"]).ok();
    let statuses = r.statuses();
    let mut twins = [statuses["s1"].as_str(), statuses["s2"].as_str()];
    twins.sort();
    assert_eq!(twins, ["cached", "ran"], "{}", r.stdout);
    assert_eq!(statuses["total"], "ran");
    let starts = r.events().iter().filter(|e| e["event"] == "start").count();
    assert_eq!(starts, 3, "c, one twin and total start: {}", r.stdout);
    assert_eq!(r.keys()["s1"], r.keys()["s2"]);
}
