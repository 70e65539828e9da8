//! Caching and freshness, on the event stream: a second run is all cached; a changed parameter
//! re-runs exactly its stage and dependents and `status` says why; reverting re-runs nothing;
//! identical upstream bytes leave downstream fresh; keys ignore formatting.

use std::collections::BTreeMap;

use serde_json::Value;

use crate::support::{Project, CHAIN};

fn sorted(v: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = v.iter().map(|s| s.to_string()).collect();
    v.sort();
    v
}

/// Stage name → reasons from `status --json`, for stale stages only.
fn stale(p: &Project, extra: &[&str]) -> BTreeMap<String, Vec<String>> {
    let mut args = vec!["status", "p.yaml", "--json"];
    args.extend_from_slice(extra);
    let run = p.run(&args).ok();
    let v: Value = serde_json::from_str(run.stdout.trim()).unwrap();
    v["stages"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["fresh"] == false)
        .map(|s| {
            let reasons = s["reasons"]
                .as_array()
                .unwrap()
                .iter()
                .map(|r| r.as_str().unwrap().to_string())
                .collect();
            (s["name"].as_str().unwrap().to_string(), reasons)
        })
        .collect()
}

/// Every file under the cache folder with its length and modification time.
fn cache_files(root: &std::path::Path) -> BTreeMap<String, (u64, std::time::SystemTime)> {
    let mut files = BTreeMap::new();
    let mut todo = vec![root.to_owned()];
    while let Some(dir) = todo.pop() {
        for item in std::fs::read_dir(&dir).unwrap() {
            let path = item.unwrap().path();
            let meta = std::fs::metadata(&path).unwrap();
            if meta.is_dir() {
                todo.push(path);
            } else {
                let name = path.strip_prefix(root).unwrap().display().to_string();
                files.insert(name, (meta.len(), meta.modified().unwrap()));
            }
        }
    }
    files
}

#[test]
fn second_run_is_all_cached() {
    let p = Project::new();
    p.file("p.yaml", CHAIN);
    let first = p.run(&["run", "p.yaml", "--json"]).ok();
    assert_eq!(first.with_status("ran"), sorted(&["a", "c", "d", "e", "s", "t"]));
    let before = cache_files(&p.join(".pipeline"));
    let second = p.run(&["run", "p.yaml", "--json"]).ok();
    // A no-op run writes nothing: every file keeps its length and modification time.
    assert_eq!(cache_files(&p.join(".pipeline")), before);
    assert_eq!(second.with_status("cached"), sorted(&["a", "c", "d", "e", "s", "t"]));
    assert!(
        second.events().iter().all(|e| e["event"] != "start"),
        "nothing starts: {}",
        second.stdout
    );
    assert_eq!(first.keys(), second.keys());
    assert_eq!(first.outputs(), second.outputs());
    // The summary has exactly the documented fields.
    let summary = second.summary();
    let mut fields: Vec<&String> = summary.as_object().unwrap().keys().collect();
    fields.sort();
    assert_eq!(fields, ["event", "ok", "stages"]);
    assert_eq!(summary["ok"], true);
    let stage = &summary["stages"][0];
    let mut fields: Vec<&String> = stage.as_object().unwrap().keys().collect();
    fields.sort();
    assert_eq!(fields, ["key", "kind", "name", "outputs", "seconds", "status"]);
    assert!(stage["key"].as_str().unwrap().len() == 64);
    assert!(stale(&p, &[]).is_empty());
}

#[test]
fn a_changed_parameter_reruns_exactly_its_stage_and_dependents() {
    let p = Project::new();
    p.file("p.yaml", CHAIN);
    let base = p.run(&["run", "p.yaml", "--json"]).ok();

    // Change `c` in the file: status names c, and a, s, t transitively, with reasons.
    p.file("p.yaml", &CHAIN.replace("with: { value: 1, rows: 3 }", "with: { value: 2, rows: 3 }"));
    let reasons = stale(&p, &[]);
    assert_eq!(reasons.keys().cloned().collect::<Vec<_>>(), sorted(&["a", "c", "s", "t"]));
    assert_eq!(reasons["c"], ["with.value 1.0 → 2.0"]);
    assert_eq!(reasons["a"], ["input a comes from c, which will re-run"]);
    assert_eq!(reasons["s"], ["input input comes from a, which will re-run"]);
    let changed = p.run(&["run", "p.yaml", "--json"]).ok();
    assert_eq!(changed.with_status("ran"), sorted(&["a", "c", "s", "t"]));
    assert_eq!(changed.with_status("cached"), sorted(&["d", "e"]));

    // Revert: nothing runs, the old entries are reused, keys are the original ones.
    p.file("p.yaml", CHAIN);
    // The original entries are still in the cache, so status calls everything fresh.
    let reasons = stale(&p, &[]);
    assert!(reasons.is_empty(), "{reasons:?}");
    let reverted = p.run(&["run", "p.yaml", "--json"]).ok();
    assert!(reverted.with_status("ran").is_empty(), "{}", reverted.stdout);
    assert_eq!(reverted.keys(), base.keys());

    // The same change with --set: the same keys as the file edit.
    // The file edit already computed these keys, so status calls everything fresh.
    let reasons = stale(&p, &["--set", "c.value=2"]);
    assert!(reasons.is_empty(), "{reasons:?}");
    let set = p.run(&["run", "p.yaml", "--json", "--set", "c.value=2"]).ok();
    assert!(
        set.with_status("ran").is_empty(),
        "the file edit already computed these: {}",
        set.stdout
    );
    assert_eq!(set.keys(), changed.keys());

    // A nested parameter through --set: `c` writes other metadata, so `a` re-runs, but `a`'s
    // output bytes do not change, so `s` and `t` stay cached.
    let nested = p.run(&["run", "p.yaml", "--json", "--set", "c.meta.label=other"]).ok();
    assert_eq!(nested.with_status("ran"), sorted(&["a", "c"]));
}

#[test]
fn identical_upstream_bytes_leave_downstream_fresh() {
    let p = Project::new();
    p.file("p.yaml", CHAIN);
    p.run(&["run", "p.yaml", "--json"]).ok();
    // `s` passes its input through: a new `ms` re-runs it, and its output bytes are the same,
    // so `t` stays cached (early cutoff).
    let r = p.run(&["run", "p.yaml", "--json", "--set", "s.ms=2"]).ok();
    assert_eq!(r.with_status("ran"), ["s"]);
    assert_eq!(r.statuses()["t"], "cached");
    // A forced re-run of `c` writes the same bytes: nothing downstream runs.
    let f = p.run(&["run", "p.yaml", "--json", "--force", "c"]).ok();
    assert_eq!(f.with_status("ran"), ["c"]);
}

#[test]
fn keys_ignore_order_comments_formatting_defaults_cwd_and_threads() {
    let a = Project::new();
    a.file("p.yaml", CHAIN);
    let base = a.run(&["run", "p.yaml", "--json", "--jobs", "1"]).ok();
    let b = Project::new();
    b.file(
        "sub/p.yaml",
        "# the same pipeline, written differently
stages:
  e: { kind: constant, with: { value: 5.0, rows: 1, add_seed: false } }   # defaults written out
  t:
    inputs:
      input: s.output
    with:
      text: sums
    kind: text
  s: { kind: sleep, with: { ms: 1 }, inputs: { input: a.sum } }
  a:
    with: { offset: 0 }
    inputs: { b: d.value, a: c.value }
    kind: add
  d:
    with:
      rows: 3
      value: 10
      meta: { label: constant }
    kind: constant
  c:
    kind: constant
    with: { rows: 3, value: 1.0 }
seed: 7
name: chain
",
    );
    let other = b.run_in(&b.join("sub"), &["run", "p.yaml", "--json", "--jobs", "3"]).ok();
    assert_eq!(other.keys(), base.keys());
    assert_eq!(other.outputs(), base.outputs());
}

#[test]
fn seeds_take_part_in_keys() {
    let p = Project::new();
    let text = "name: s\nseed: 1\nstages:\n  c: { kind: constant, with: { add_seed: true } }\n  d: { kind: constant, seed: 9, with: { add_seed: true } }\n";
    p.file("p.yaml", text);
    p.run(&["run", "p.yaml", "--json"]).ok();
    p.file("p.yaml", &text.replace("seed: 1", "seed: 2"));
    let reasons = stale(&p, &[]);
    assert_eq!(reasons.keys().cloned().collect::<Vec<_>>(), ["c"]);
    assert_eq!(reasons["c"], ["seed 1 → 2"]);
}

#[test]
fn only_runs_the_stage_and_its_ancestors() {
    let p = Project::new();
    p.file("p.yaml", CHAIN);
    let r = p.run(&["run", "p.yaml", "--json", "--only", "a"]).ok();
    assert_eq!(r.statuses().keys().cloned().collect::<Vec<_>>(), sorted(&["a", "c", "d"]));
    // Nothing was written for the others.
    let reasons = stale(&p, &[]);
    assert_eq!(reasons.keys().cloned().collect::<Vec<_>>(), sorted(&["e", "s", "t"]));
    assert_eq!(reasons["e"], ["never run"]);
    assert!(!p.join("results/sums.txt").exists());
}

#[test]
fn dry_run_says_what_would_run_and_runs_nothing() {
    let p = Project::new();
    p.file("p.yaml", CHAIN);
    let r = p.run(&["run", "p.yaml", "--dry-run", "--json"]).ok();
    let v: Value = serde_json::from_str(r.stdout.trim()).unwrap();
    assert_eq!(v["stages"].as_array().unwrap().len(), 6);
    assert!(!p.join(".pipeline").exists());
}

#[test]
fn moving_the_data_folder_recomputes_nothing() {
    let p = Project::new();
    let triangle = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
    p.file("here/kit/a.obj", triangle);
    p.file("here/kit/b.obj", &triangle.replace("v 0 1 0", "v 0 2 0"));
    let pipeline = |path: &str| {
        format!(
            "name: moved\nstages:\n  load:\n    kind: load_meshes\n    with: {{ path: {path} }}\n\
             outputs:\n  load.meshes: out.parquet\n"
        )
    };
    p.file("p.yaml", &pipeline("here/kit"));
    let first = p.run(&["run", "p.yaml", "--json"]).ok();
    assert_eq!(first.with_status("ran"), ["load"]);
    let written = std::fs::read(p.join("out.parquet")).unwrap();

    // The same files elsewhere, named by an absolute path: the key stays, nothing runs.
    std::fs::create_dir_all(p.join("there")).unwrap();
    std::fs::rename(p.join("here/kit"), p.join("there/kit")).unwrap();
    let moved = p.join("there/kit").display().to_string();
    p.file("p.yaml", &pipeline(&moved));
    assert!(stale(&p, &[]).is_empty(), "{:?}", stale(&p, &[]));
    let second = p.run(&["run", "p.yaml", "--json"]).ok();
    assert_eq!(second.with_status("cached"), ["load"]);
    assert_eq!(first.keys(), second.keys());
    assert_eq!(std::fs::read(p.join("out.parquet")).unwrap(), written);

    // Changed content is another key, and status says the files changed.
    p.file("there/kit/b.obj", triangle);
    assert_eq!(stale(&p, &[])["load"], ["files read from outside the cache changed"]);
}
