//! The other commands: `check`, `dag`, `stages`, `export`, `exec`, `verify`, `gc`, and
//! `outputs:`.

use serde_json::Value;

use crate::support::{read_table, Project, CHAIN};

fn read_parquet_values(path: &std::path::Path) -> Vec<f64> {
    use arrow::array::AsArray;
    let batch = read_table(path);
    batch
        .column_by_name("value")
        .unwrap()
        .as_primitive::<arrow::datatypes::Float64Type>()
        .values()
        .to_vec()
}

#[test]
fn outputs_are_written_after_a_run() {
    let p = Project::new();
    p.file("p.yaml", CHAIN);
    p.run(&["run", "p.yaml", "--json"]).ok();
    assert_eq!(read_parquet_values(&p.join("results/sums.parquet")), vec![11.0, 11.0, 11.0]);
    assert_eq!(std::fs::read_to_string(p.join("results/sums.txt")).unwrap(), "sums\n11\n11\n11");
    // Outputs get the permissions of any new file (umask applied), not a temporary file's 0600.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = |path: &std::path::Path| std::fs::metadata(path).unwrap().permissions().mode();
        std::fs::write(p.join("results/plain.txt"), "x").unwrap();
        assert_eq!(mode(&p.join("results/sums.parquet")), mode(&p.join("results/plain.txt")));
    }
    // Removed outputs come back on a cached run.
    std::fs::remove_file(p.join("results/sums.txt")).unwrap();
    let r = p.run(&["run", "p.yaml", "--json"]).ok();
    assert!(r.with_status("ran").is_empty());
    assert!(p.join("results/sums.txt").exists());
}

#[test]
fn without_a_terminal_progress_is_one_line_per_event_and_q_silences_it() {
    let p = Project::new();
    p.file("p.yaml", CHAIN);
    // The test's stderr is a pipe, not a terminal: a log.
    let r = p.run(&["run", "p.yaml"]).ok();
    assert!(r.stdout.is_empty(), "{}", r.stdout);
    let lines: Vec<&str> = r.stderr.lines().collect();
    for stage in ["c", "d", "a", "s", "t", "e"] {
        let kind = |l: &str| l.split_whitespace().nth(2).map(str::to_owned);
        let start = lines.iter().position(|l| l.starts_with(&format!("  start   {stage} (")));
        let ran = lines.iter().position(|l| l.starts_with(&format!("  ran     {stage} (")));
        let (Some(start), Some(ran)) = (start, ran) else { panic!("{stage}: {}", r.stderr) };
        assert!(start < ran, "{}", r.stderr);
        assert_eq!(kind(lines[start]), kind(lines[ran]));
    }
    assert!(
        lines.iter().any(|l| l.starts_with("  wrote   ") && l.ends_with("results/sums.parquet")),
        "{}",
        r.stderr
    );
    assert_eq!(lines.last(), Some(&"6 ran, 0 cached, 6 stages"), "{}", r.stderr);
    // Cached stages print nothing of their own; the summary counts them.
    let r = p.run(&["run", "p.yaml"]).ok();
    assert!(!r.stderr.contains("  start"), "{}", r.stderr);
    assert_eq!(r.stderr.lines().last(), Some("0 ran, 6 cached, 6 stages"), "{}", r.stderr);
    let r = p.run(&["run", "p.yaml", "--force", "s", "-q"]).ok();
    assert_eq!(r.stderr, "");
}

#[test]
fn check_dag_and_status_text() {
    let p = Project::new();
    p.file("p.yaml", CHAIN);
    let r = p.run(&["check", "p.yaml"]).ok();
    assert_eq!(r.stdout.trim(), "p.yaml: ok (6 stages)");
    let text = p.run(&["dag", "p.yaml"]).ok().stdout;
    assert!(text.contains("a (add)\n  a ← c.value\n  b ← d.value"), "{text}");
    let dot = p.run(&["dag", "p.yaml", "--format", "dot"]).ok().stdout;
    assert!(
        dot.starts_with("digraph \"chain\" {")
            && dot.contains("\"c\" -> \"a\" [label=\"value → a\"];"),
        "{dot}"
    );
    let mermaid = p.run(&["dag", "p.yaml", "--format", "mermaid"]).ok().stdout;
    assert!(
        mermaid.starts_with("flowchart LR") && mermaid.contains("  s -->|output → input| t"),
        "{mermaid}"
    );
    let status = p.run(&["status", "p.yaml"]).ok().stdout;
    assert!(status.contains("stale  c: never run"), "{status}");
    assert!(!p.join(".pipeline").exists(), "status does not create the cache");
}

#[test]
fn stages_lists_kinds_ports_and_params() {
    let p = Project::new();
    let r = p.run(&["stages", "--json"]).ok();
    let v: Value = serde_json::from_str(r.stdout.trim()).unwrap();
    let constant = v["kinds"].as_array().unwrap().iter().find(|k| k["kind"] == "constant").unwrap();
    assert_eq!(constant["outputs"][0]["name"], "value");
    assert_eq!(constant["outputs"][0]["type"], "number");
    let params = constant["params"].as_array().unwrap();
    let rows = params.iter().find(|p| p["name"] == "rows").unwrap();
    assert_eq!(rows["default"], 1);
    assert!(rows["type"].as_str().unwrap().starts_with("integer"), "{rows}");
    assert!(rows["doc"].as_str().unwrap().contains("How many rows"), "{rows}");
    assert!(
        params.iter().any(|p| p["name"] == "meta.label" && p["default"] == "constant"),
        "{params:?}"
    );
    // The visuomotor figures, with their variadic inputs beside the named ones.
    let kind =
        |name: &str| v["kinds"].as_array().unwrap().iter().find(|k| k["kind"] == name).cloned();
    let recon = kind("vaegan_figures").expect("vaegan_figures is listed");
    assert_eq!(recon["outputs"][0]["name"], "reconstructions");
    let inputs: Vec<&str> =
        recon["inputs"].as_array().unwrap().iter().map(|i| i["name"].as_str().unwrap()).collect();
    assert_eq!(inputs, ["demos", "checkpoints"]);
    let bars = kind("success_figure").expect("success_figure is listed");
    let outputs: Vec<&str> =
        bars["outputs"].as_array().unwrap().iter().map(|o| o["name"].as_str().unwrap()).collect();
    assert_eq!(outputs, ["figure", "svg"]);
    let text = p.run(&["stages", "sum"]).ok().stdout;
    assert!(text.starts_with("sum (version 1): "), "{text}");
    assert!(text.contains("terms") && text.contains("any names"), "{text}");
}

#[test]
fn export_copies_one_artifact_as_parquet_or_csv() {
    let p = Project::new();
    p.file("p.yaml", CHAIN);
    p.run(&["run", "p.yaml", "-q"]).ok();
    p.run(&["export", "p.yaml", "a.sum", "-o", "out/sum.parquet"]).ok();
    assert_eq!(read_parquet_values(&p.join("out/sum.parquet")), vec![11.0, 11.0, 11.0]);
    p.run(&["export", "p.yaml", "a.sum", "-o", "sum.csv"]).ok();
    assert_eq!(std::fs::read_to_string(p.join("sum.csv")).unwrap(), "value\n11.0\n11.0\n11.0\n");
    p.run(&["export", "p.yaml", "t.file", "-o", "t.txt"]).ok();
    assert!(std::fs::read_to_string(p.join("t.txt")).unwrap().starts_with("sums\n"));
    // A stage whose parameters changed has nothing to export yet.
    let r = p.run(&["export", "p.yaml", "a.sum", "-o", "x.parquet", "--set", "a.offset=1"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("run the pipeline first"), "{}", r.stderr);
}

#[test]
fn export_writes_a_meshes_artifact_as_mesh_files() {
    let p = Project::new();
    p.file(
        "m.yaml",
        "name: m\nseed: 3\nstages:\n  prior: { kind: csg_prior, with: { count: 2, resolution: 16 } }\n  \
         mesh: { kind: remesh, inputs: { voxels: prior.voxels } }\n",
    );
    p.run(&["run", "m.yaml", "-q"]).ok();
    for format in ["obj", "ply", "stl"] {
        let dir = format!("out-{format}");
        p.run(&["export", "m.yaml", "mesh.meshes", "--mesh-format", format, "-o", &dir]).ok();
        let mut files: Vec<String> = std::fs::read_dir(p.join(&dir))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        files.sort();
        assert_eq!(files, [format!("000000.{format}"), format!("000001.{format}")]);
    }
    // An OBJ has one `v` line per vertex and one `f` line per face of a closed surface.
    let obj = std::fs::read_to_string(p.join("out-obj/000000.obj")).unwrap();
    let faces = obj.lines().filter(|l| l.starts_with("f ")).count();
    let vertices = obj.lines().filter(|l| l.starts_with("v ")).count();
    assert!(faces > 0 && vertices > 0, "{obj}");
    assert_eq!(
        vertices as i64 - faces as i64 / 2,
        2,
        "χ = V − E + F = V − F/2 = 2 for a sphere-like object"
    );
    // Usage errors: exit 2 before anything is written.
    let r = p.run(&["export", "m.yaml", "mesh.meshes", "--mesh-format", "fbx", "-o", "x"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("expected obj, ply or stl"), "{}", r.stderr);
    let r = p.run(&["export", "m.yaml", "prior.voxels", "--mesh-format", "obj", "-o", "x"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("is a `voxels` artifact"), "{}", r.stderr);
    assert!(!p.join("x").exists());
}

#[test]
fn exec_runs_one_kind_on_files() {
    let p = Project::new();
    p.file("p.yaml", CHAIN);
    p.run(&["run", "p.yaml", "-q"]).ok();
    let r = p
        .run(&[
            "exec",
            "add",
            "--input",
            "a=results/sums.parquet",
            "--input",
            "b=results/sums.parquet",
            "--set",
            "offset=0.5",
            "--out",
            "x",
        ])
        .ok();
    assert_eq!(r.stdout.trim(), "x/sum.parquet");
    assert_eq!(read_parquet_values(&p.join("x/sum.parquet")), vec![22.5, 22.5, 22.5]);
    let r = p.run(&["exec", "text", "--set", "text=hi", "--out", "y"]).ok();
    assert_eq!(r.stdout.trim(), "y/file.txt");
    assert_eq!(std::fs::read_to_string(p.join("y/file.txt")).unwrap(), "hi");
    let r = p.run(&["exec", "add", "--out", "z"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("needs `--input a=FILE`"), "{}", r.stderr);
    let r = p.run(&["exec", "constant", "--set", "rows=0", "--out", "z"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("must be between 1 and 1000000"), "{}", r.stderr);
    // A type error names the parameter, as in a pipeline file.
    let r = p.run(&["exec", "pick_sim", "--set", "tasks=[pick, jump]", "--out", "z"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("parameter `tasks`: unknown variant `jump`"), "{}", r.stderr);
    let r = p.run(&["exec", "fail", "--out", "z"]);
    assert_eq!(r.code, 1);
    assert!(r.stderr.contains("the fail stage gave up: failed on purpose"), "{}", r.stderr);
}

#[test]
fn verify_and_gc() {
    let p = Project::new();
    p.file("p.yaml", CHAIN);
    p.run(&["run", "p.yaml", "-q"]).ok();
    p.run(&["run", "p.yaml", "-q", "--set", "c.value=4"]).ok();
    p.run(&["run", "p.yaml", "-q", "--set", "c.value=5"]).ok();
    let v = p.run(&["verify"]).ok();
    assert!(v.stdout.trim_end().ends_with("clean"), "{}", v.stdout);
    // gc keeps the file's current keys (value 1) and the last run's (value 5); value 4 goes.
    let dry = p.run(&["gc", "--dry-run", "p.yaml"]).ok();
    assert!(dry.stdout.starts_with("would remove 4 entries"), "{}", dry.stdout);
    let r = p.run(&["run", "p.yaml", "--json", "--set", "c.value=4", "--dry-run"]).ok();
    assert!(r.stdout.contains("\"fresh\":true"), "a dry run removes nothing: {}", r.stdout);
    let gc = p.run(&["gc", "p.yaml"]).ok();
    assert!(gc.stdout.starts_with("removed 4 entries"), "{}", gc.stdout);
    let r = p.run(&["run", "p.yaml", "--json"]).ok();
    assert!(r.with_status("ran").is_empty(), "{}", r.stdout);
    let r = p.run(&["run", "p.yaml", "--json", "--set", "c.value=5"]).ok();
    assert!(r.with_status("ran").is_empty(), "{}", r.stdout);
    let r = p.run(&["run", "p.yaml", "--json", "--set", "c.value=4"]).ok();
    assert_eq!(r.with_status("ran"), ["a", "c", "s", "t"]);
    let v = p.run(&["verify", "--json"]).ok();
    let report: Value = serde_json::from_str(v.stdout.trim()).unwrap();
    assert_eq!(report["clean"], true);
}

#[test]
fn a_corrupt_object_is_recomputed() {
    let p = Project::new();
    p.file("p.yaml", CHAIN);
    let first = p.run(&["run", "p.yaml", "--json"]).ok();
    let digest = first.outputs()["a"]["sum"].as_str().unwrap().to_string();
    let object = p.join(&format!(".pipeline/objects/{}/{}", &digest[..2], &digest[2..]));
    let mut bytes = std::fs::read(&object).unwrap();
    bytes[10] ^= 0xff;
    std::fs::write(&object, bytes).unwrap();
    // `s` is forced, so it reads `a`'s object: corrupt, so `a` is recomputed.
    let r = p.run(&["run", "p.yaml", "--json", "--force", "s"]).ok();
    let corrupt: Vec<Value> = r.events().into_iter().filter(|e| e["event"] == "corrupt").collect();
    assert_eq!(corrupt.len(), 1, "{}", r.stdout);
    assert_eq!(corrupt[0]["stage"], "a");
    assert_eq!(r.statuses()["a"], "ran");
    assert_eq!(r.outputs(), first.outputs());
    assert!(p.run(&["verify"]).ok().stdout.trim_end().ends_with("clean"));
}
