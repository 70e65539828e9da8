//! Concurrency on the event stream: independent stages run at once (they meet), `--jobs 1`
//! runs one at a time (each stage finishes before the next starts), the digests are the same
//! either way; a failing stage stops only its dependents. No clock is read: the order of the
//! events is the evidence.

use serde_json::Value;

use crate::support::{command, Project};

const FAN: &str = "\
name: fan
stages:
  c: { kind: constant, with: { value: 3 } }
  s1: { kind: sleep, inputs: { input: c.value }, with: { ms: 30 } }
  s2: { kind: sleep, inputs: { input: c.value }, with: { ms: 31 } }
  s3: { kind: sleep, inputs: { input: c.value }, with: { ms: 32 } }
  total: { kind: sum, inputs: { x: s1.output, y: s2.output, z: s3.output } }
";

/// Three stages that can only finish together: each waits until all three have arrived.
fn meeting(dir: &str) -> String {
    let meet = |me: &str| {
        format!("  {me}: {{ kind: meet, inputs: {{ input: c.value }}, with: {{ dir: '{dir}', me: {me}, count: 3 }} }}\n")
    };
    format!(
        "name: meeting\nstages:\n  c: {{ kind: constant, with: {{ value: 3 }} }}\n{}{}{}  total: {{ kind: sum, inputs: {{ x: m1.output, y: m2.output, z: m3.output }} }}\n",
        meet("m1"),
        meet("m2"),
        meet("m3")
    )
}

/// The `(event, stage)` pairs of starts and finishes of stages that ran, in order.
fn order(events: &[Value]) -> Vec<(String, String)> {
    events
        .iter()
        .filter(|e| e["event"] == "start" || (e["event"] == "finish" && e["status"] == "ran"))
        .map(|e| (e["event"].as_str().unwrap().into(), e["stage"].as_str().unwrap().into()))
        .collect()
}

fn at(order: &[(String, String)], event: &str, stage: &str) -> usize {
    order
        .iter()
        .position(|(e, s)| e == event && s == stage)
        .unwrap_or_else(|| panic!("no {event} of {stage} in {order:?}"))
}

#[test]
fn independent_stages_run_at_once_and_jobs_one_serializes() {
    let p = Project::new();
    let dir = p.path().join("meeting");
    p.file("m.yaml", &meeting(&dir.display().to_string()));
    let met = p.run(&["run", "m.yaml", "--json", "--jobs", "3"]).ok();
    let o = order(&met.events());
    // All three started before any of them finished, and the sum started after all finished.
    let last_start = ["m1", "m2", "m3"].iter().map(|s| at(&o, "start", s)).max().unwrap();
    let first_finish = ["m1", "m2", "m3"].iter().map(|s| at(&o, "finish", s)).min().unwrap();
    let last_finish = ["m1", "m2", "m3"].iter().map(|s| at(&o, "finish", s)).max().unwrap();
    assert!(last_start < first_finish, "{o:?}");
    assert!(at(&o, "start", "total") > last_finish, "{o:?}");

    let wide = Project::new();
    wide.file("p.yaml", FAN);
    let parallel = wide.run(&["run", "p.yaml", "--json", "--jobs", "3"]).ok();
    let narrow = Project::new();
    narrow.file("p.yaml", FAN);
    let serial = narrow.run(&["run", "p.yaml", "--json", "--jobs", "1"]).ok();
    // With one worker every start is followed by its own finish.
    let o = order(&serial.events());
    assert_eq!(o.len(), 10, "{o:?}");
    for pair in o.chunks(2) {
        assert_eq!((pair[0].0.as_str(), pair[1].0.as_str()), ("start", "finish"), "{o:?}");
        assert_eq!(pair[0].1, pair[1].1, "{o:?}");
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
    p.file("p.yaml", FAN);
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
