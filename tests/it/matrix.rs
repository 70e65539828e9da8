//! Sweeps: `matrix:` stages expand into instances that follow each other along the graph and
//! are gathered with `[*]`; keys are per instance (adding a value runs exactly the new
//! instances, removing or reordering runs nothing but the gathering stage when its set
//! changes); the CLI names instances everywhere.

use std::collections::BTreeMap;

use arrow::array::{Array, Float64Array, Int64Array};
use serde_json::Value;

use crate::support::{read_table, Project, Run};

/// c over seeds → d follows c → total gathers d; one file per instance and one gathered table.
const SWEEP: &str = "\
name: sweep
stages:
  c:
    kind: constant
    matrix: { seed: [1, 2, 3] }
    with: { add_seed: true, rows: 2 }
  d:
    kind: add
    inputs: { a: c.value }
    with: { offset: 10 }
  total:
    kind: sum
    inputs: { all: \"d.sum[*]\" }
outputs:
  d.sum: out/d_{seed}.parquet
  d.sum[*]: out/all.parquet
  total.total: out/total.parquet
";

fn ran(r: &Run) -> Vec<String> {
    r.with_status("ran")
}

fn sorted(v: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = v.iter().map(|s| s.to_string()).collect();
    v.sort();
    v
}

fn values(path: &std::path::Path) -> Vec<f64> {
    let t = read_table(path);
    let c = t.column_by_name("value").unwrap().as_any().downcast_ref::<Float64Array>().unwrap();
    c.values().to_vec()
}

#[test]
fn instances_run_once_follow_and_gather() {
    let p = Project::new();
    p.file("p.yaml", SWEEP);
    let first = p.run(&["run", "p.yaml", "--json"]).ok();
    let all = ["c@seed=1", "c@seed=2", "c@seed=3", "d@seed=1", "d@seed=2", "d@seed=3", "total"];
    assert_eq!(ran(&first), sorted(&all));
    // Each instance has its seed; d follows c instance for instance.
    assert_eq!(values(&p.join("out/d_2.parquet")), [12.0, 12.0]);
    assert_eq!(values(&p.join("out/total.parquet")), [2.0 * (11.0 + 12.0 + 13.0)]);
    // The gathered table carries the axis column, in the order of the values.
    let g = read_table(&p.join("out/all.parquet"));
    let seeds = g.column_by_name("seed").unwrap().as_any().downcast_ref::<Int64Array>().unwrap();
    assert_eq!(seeds.values(), &[1, 1, 2, 2, 3, 3]);
    assert_eq!(engine::artifact::gathered_axes(&g), ["seed"]);
    // The summary names instances and their axis values.
    let summary = first.summary();
    let d2 =
        summary["stages"].as_array().unwrap().iter().find(|s| s["name"] == "d@seed=2").unwrap();
    assert_eq!(d2["instance_of"], "d");
    assert_eq!(d2["axes"], serde_json::json!({"seed": 2}));
    let total =
        summary["stages"].as_array().unwrap().iter().find(|s| s["name"] == "total").unwrap();
    assert!(total.get("instance_of").is_none() && total.get("axes").is_none());

    let second = p.run(&["run", "p.yaml", "--json"]).ok();
    assert!(ran(&second).is_empty(), "{:?}", ran(&second));
}

#[test]
fn adding_removing_and_reordering_values_run_only_what_changed() {
    let p = Project::new();
    p.file("p.yaml", SWEEP);
    assert_eq!(ran(&p.run(&["run", "p.yaml", "--json"]).ok()).len(), 7);
    // One more value: exactly its chain and the gatherer.
    let added = p.run(&["run", "p.yaml", "--json", "--set", "c.matrix.seed=[1, 2, 3, 4]"]).ok();
    assert_eq!(ran(&added), sorted(&["c@seed=4", "d@seed=4", "total"]));
    assert_eq!(values(&p.join("out/total.parquet")), [2.0 * (11.0 + 12.0 + 13.0 + 14.0)]);
    // Reordered values and a file with the axes in another order: nothing runs.
    let reordered = p.run(&["run", "p.yaml", "--json", "--set", "c.matrix.seed=[4, 3, 1, 2]"]).ok();
    assert!(ran(&reordered).is_empty(), "{:?}", ran(&reordered));
    // A value removed: the remaining instances are cached; the gatherer's set changed.
    let removed = p.run(&["run", "p.yaml", "--json", "--set", "c.matrix.seed=[1, 3]"]).ok();
    assert_eq!(ran(&removed), ["total"]);
    assert_eq!(removed.statuses().len(), 5);
    // Back to the file's values: the first total is still cached.
    assert!(ran(&p.run(&["run", "p.yaml", "--json"]).ok()).is_empty());
    // status says which member a gathering stage gained.
    let status = p.run(&["status", "p.yaml", "--set", "c.matrix.seed=[1, 2, 3, 5]"]).ok().stdout;
    assert!(status.contains("stale  c@seed=5: never run"), "{status}");
    assert!(
        status.contains("stale  total: input all[seed=5] comes from d@seed=5, which will re-run"),
        "{status}"
    );
    assert!(status.contains("fresh  d@seed=3"), "{status}");
}

#[test]
fn mappings_nested_references_and_several_axes() {
    let p = Project::new();
    let text = "\
name: m
stages:
  c:
    kind: constant
    matrix:
      w: [{ name: small, v: 1 }, { name: big, v: 5 }]
      rows: [1, 2]
    with: { value: \"${matrix.w.v}\", rows: \"${matrix.rows}\", meta: { label: \"w=${matrix.w.name}\" } }
outputs:
  c.value: out/{w}-{rows}.parquet
";
    p.file("p.yaml", text);
    let r = p.run(&["run", "p.yaml", "--json"]).ok();
    assert_eq!(
        ran(&r),
        sorted(&["c@rows=1,w=small", "c@rows=2,w=small", "c@rows=1,w=big", "c@rows=2,w=big"])
    );
    assert_eq!(values(&p.join("out/big-2.parquet")), [5.0, 5.0]);
    let t = read_table(&p.join("out/small-1.parquet"));
    assert_eq!(t.schema().metadata()["label"], "w=small");
    // The axes in the other order in the file: the same instances, all cached.
    let swapped = text.replace(
        "      w: [{ name: small, v: 1 }, { name: big, v: 5 }]\n      rows: [1, 2]\n",
        "      rows: [2, 1]\n      w: [{ name: big, v: 5 }, { name: small, v: 1 }]\n",
    );
    p.file("p.yaml", &swapped);
    assert!(ran(&p.run(&["run", "p.yaml", "--json"]).ok()).is_empty());
}

#[test]
fn inputs_with_the_same_axes_pair_and_own_axes_multiply() {
    let p = Project::new();
    p.file(
        "p.yaml",
        "\
name: pair
stages:
  x:
    kind: constant
    matrix: { seed: [1, 2] }
    with: { add_seed: true }
  y:
    kind: constant
    matrix: { seed: [1, 2] }
    with: { add_seed: true, value: 100 }
  s:
    kind: add
    inputs: { a: x.value, b: y.value }
    matrix: { offset: [0, 1000] }
    with: { offset: \"${matrix.offset}\" }
outputs:
  s.sum: out/{seed}_{offset}.parquet
",
    );
    let r = p.run(&["run", "p.yaml", "--json"]).ok();
    assert_eq!(r.statuses().len(), 8);
    assert_eq!(values(&p.join("out/2_1000.parquet")), [2.0 + 102.0 + 1000.0]);
    assert_eq!(values(&p.join("out/1_0.parquet")), [1.0 + 101.0]);
}

#[test]
fn the_cli_names_instances() {
    let p = Project::new();
    p.file("p.yaml", SWEEP);
    let check = p.run(&["check", "p.yaml"]).ok().stdout;
    assert_eq!(check.trim(), "p.yaml: ok (3 stages, 7 instances)");

    // --only one instance: it and what it depends on.
    let only = p.run(&["run", "p.yaml", "--json", "--only", "d@seed=2"]).ok();
    assert_eq!(ran(&only), sorted(&["c@seed=2", "d@seed=2"]));
    let only_stage = p.run(&["run", "p.yaml", "--json", "--only", "c"]).ok();
    assert_eq!(ran(&only_stage), sorted(&["c@seed=1", "c@seed=3"]));
    p.run(&["run", "p.yaml", "--json"]).ok();

    // --set on one instance re-runs it and what depends on it; status says why.
    let status = p.run(&["status", "p.yaml", "--set", "d@seed=2.offset=40"]).ok().stdout;
    assert!(status.contains("stale  d@seed=2: with.offset 10.0 → 40.0"), "{status}");
    assert!(status.contains("fresh  d@seed=1"), "{status}");
    let set = p.run(&["run", "p.yaml", "--json", "--set", "d@seed=2.offset=40"]).ok();
    assert_eq!(ran(&set), sorted(&["d@seed=2", "total"]));
    assert_eq!(values(&p.join("out/d_2.parquet")), [42.0, 42.0]);
    let v: Value =
        serde_json::from_str(p.run(&["status", "p.yaml", "--json"]).ok().stdout.trim()).unwrap();
    let d2 = v["stages"].as_array().unwrap().iter().find(|s| s["name"] == "d@seed=2").unwrap();
    // Without the override its earlier result is still in the cache.
    assert_eq!(d2["fresh"], true);
    assert_eq!(d2["instance_of"], "d");
    assert_eq!(d2["axes"]["seed"], 2);

    // export one instance, and all of them as one table.
    p.run(&["run", "p.yaml", "--json"]).ok();
    p.run(&["export", "p.yaml", "d@seed=3.sum", "-o", "x.parquet"]).ok();
    assert_eq!(values(&p.join("x.parquet")), [13.0, 13.0]);
    p.run(&["export", "p.yaml", "d.sum[*]", "-o", "all.csv"]).ok();
    let csv = std::fs::read_to_string(p.join("all.csv")).unwrap();
    assert!(csv.starts_with("seed,value\n1,11.0\n"), "{csv}");
    let r = p.run(&["export", "p.yaml", "d.sum", "-o", "y.parquet"]);
    assert_eq!(r.code, 2);
    assert!(
        r.stderr.contains("`d` has 3 instances: name one (e.g. `d@seed=1.sum`)"),
        "{}",
        r.stderr
    );

    // dag groups the instances in every format.
    let text = p.run(&["dag", "p.yaml"]).ok().stdout;
    assert!(
        text.contains("d (add): 3 instances over seed\n  d@seed=1\n    a ← c@seed=1.value\n"),
        "{text}"
    );
    assert!(text.contains("total (sum)\n  all ← d.sum[*] (3 instances)"), "{text}");
    let dot = p.run(&["dag", "p.yaml", "--format", "dot"]).ok().stdout;
    assert!(dot.contains("subgraph \"cluster_d\" {"), "{dot}");
    assert!(dot.contains("\"d_2\" -> \"total\""), "{dot}");
    let mermaid = p.run(&["dag", "p.yaml", "--format", "mermaid"]).ok().stdout;
    assert!(mermaid.contains("subgraph c [\"c (constant) over seed\"]"), "{mermaid}");
    assert!(mermaid.contains("c_0 -->|value → a| d_0"), "{mermaid}");
}

#[test]
fn labels_with_dots_can_be_selected() {
    let p = Project::new();
    p.file(
        "p.yaml",
        "\
name: lr
stages:
  c:
    kind: constant
    matrix: { lr: [0.5, 0.25] }
    with: { value: \"${matrix.lr}\" }
",
    );
    let r = p.run(&["run", "p.yaml", "--json", "--set", "c@lr=0.25.rows=3"]).ok();
    let by_name: BTreeMap<String, Value> = r.outputs();
    assert_eq!(by_name.len(), 2);
    let status = p.run(&["status", "p.yaml"]).ok().stdout;
    assert!(status.contains("stale  c@lr=0.25: with.rows 3 → 1"), "{status}");
    assert!(status.contains("fresh  c@lr=0.5"), "{status}");
    let bad = p.run(&["run", "p.yaml", "--only", "c@lr=0.3"]);
    assert_eq!(bad.code, 2);
    assert!(bad.stderr.contains("stage `c` has no instance `c@lr=0.3`"), "{}", bad.stderr);
}
