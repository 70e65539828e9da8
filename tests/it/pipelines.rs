//! The shipped pipelines in `pipelines/`: `pipeline check` accepts every one (and every recorded
//! experiment's `docs/results/*/pipeline.yaml`), and a tiny variant of each (shrunk with `--set`)
//! runs end to end.

use std::path::Path;
use std::process::Command;

use arrow::array::Array;

use crate::support::{read_table, Project};

#[test]
fn every_shipped_pipeline_checks() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files: Vec<_> = std::fs::read_dir(root.join("pipelines"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "yaml"))
        .collect();
    files.sort();
    let names: Vec<String> =
        files.iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(names, ["components.yaml", "grasp.yaml", "quick.yaml"]);
    // The pipelines of recorded experiments that are not a shipped file with `--set`.
    let recorded: Vec<_> = std::fs::read_dir(root.join("docs/results"))
        .unwrap()
        .map(|e| e.unwrap().path().join("pipeline.yaml"))
        .filter(|p| p.exists())
        .collect();
    assert!(!recorded.is_empty(), "no docs/results/*/pipeline.yaml");
    for file in files.iter().chain(&recorded) {
        let out = Command::new(env!("CARGO_BIN_EXE_pipeline"))
            .arg("check")
            .arg(file)
            .current_dir(root)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{} does not check:\n{}",
            file.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// `--set` arguments that shrink a shipped experiment to seconds: a GAN of width 4, two
/// iterations per training stage at batch 2, three samples per branch, two grasps per object.
fn tiny_settings(extra: &[&str]) -> Vec<String> {
    let net =
        ["g_widths=[4,4,4]", "d_widths=[4,4,4]", "z_dim=4", "mbd_kernels=2", "mbd_kernel_dim=2"];
    let mut sets: Vec<String> = net.iter().map(|kv| format!("gan.{kv}")).collect();
    // `pg` and `plain` (the same finetune with constant weights) continue `gan`'s checkpoint.
    sets.extend(["gan.batch_size=2", "gan.iterations=2"].map(String::from));
    for stage in ["pg", "plain"] {
        sets.extend([format!("{stage}.iterations=2"), format!("{stage}.batch_size=2")]);
    }
    sets.extend(["sample_pg.count=3", "sample_plain.count=3"].map(String::from));
    sets.extend(extra.iter().map(|s| s.to_string()));
    sets.into_iter().flat_map(|s| ["--set".to_string(), s]).collect()
}

/// Copies the shipped pipeline `file` into `p` and runs it, shrunk by `sets`, twice: the first
/// run makes every output, the second executes nothing.
fn run_tiny(p: &Project, file: &str, sets: &[String], results: &str) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    p.file(file, &std::fs::read_to_string(root.join("pipelines").join(file)).unwrap());
    let mut args: Vec<&str> = vec!["run", file, "--json"];
    args.extend(sets.iter().map(String::as_str));
    let first = p.run(&args);
    assert_eq!(first.code, 0, "{file}: {}\n{}", first.stderr, first.stdout);
    // With a tiny GAN every quality can be equal (all weights 1), so `pg` and `plain` can make
    // identical checkpoints whose downstream keys then coincide: one branch runs, one is cached.
    let executed = first.statuses().values().filter(|s| *s == "ran" || *s == "cached").count();
    assert_eq!(executed, first.statuses().len(), "{file}: {}", first.stdout);
    assert!(first.with_status("ran").len() > 8, "{file}: {}", first.stdout);
    assert!(executed > 10, "{file}: {}", first.stdout);
    let second = p.run(&args);
    assert_eq!(second.code, 0, "{file}: {}", second.stderr);
    assert!(second.with_status("ran").is_empty(), "{file} second run: {}", second.stdout);
    // The figure is a real PNG of a readable size; the tables open with the documented columns.
    let png = std::fs::read(p.join(&format!("{results}/histogram.png"))).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let (w, h) = (
        u32::from_be_bytes(png[16..20].try_into().unwrap()),
        u32::from_be_bytes(png[20..24].try_into().unwrap()),
    );
    assert!(w >= 400 && h >= 300, "histogram is {w}x{h}");
    let summary = read_table(&p.join(&format!("{results}/summary.parquet")));
    let columns: Vec<String> = summary.schema().fields().iter().map(|f| f.name().clone()).collect();
    for c in ["series", "n", "mean", "std", "median", "mode", "min", "max", "shift_std"] {
        assert!(columns.iter().any(|x| x == c), "summary lacks {c}: {columns:?}");
    }
    assert_eq!(summary.num_rows(), 2);
    for scores in ["scores_pg", "scores_plain"] {
        let t = read_table(&p.join(&format!("{results}/{scores}.parquet")));
        assert_eq!(t.num_rows(), 3, "{scores}");
        assert!(t.column_by_name("score").is_some(), "{scores}");
    }
    // Both branches are the finetune: both logs have the batch quality and the diagnostics.
    for log in ["log_pg", "log_plain"] {
        let t = read_table(&p.join(&format!("{results}/{log}.parquet")));
        for c in ["quality_mean", "quality_std", "quality_d_corr", "effective_batch", "weight_mean"]
        {
            assert!(t.column_by_name(c).is_some(), "{log} lacks {c}");
        }
        assert_eq!(t.column_by_name("quality_mean").unwrap().null_count(), 0, "{log}");
    }
}

#[test]
fn tiny_grasp_and_quick_pipelines_run_end_to_end() {
    let grasp = [
        "prior.count=8",
        "pg.quality.grasp.grasps=2",
        "pg.quality.grasp.samples=3",
        "plain.quality.grasp.grasps=2",
        "plain.quality.grasp.samples=3",
        "quality_pg.grasps=2",
        "quality_pg.samples=3",
        "quality_plain.grasps=2",
        "quality_plain.samples=3",
    ];
    run_tiny(&Project::new(), "grasp.yaml", &tiny_settings(&grasp), "results/grasp");
    run_tiny(&Project::new(), "quick.yaml", &tiny_settings(&grasp), "results/quick");
}

#[test]
fn tiny_components_pipeline_runs_end_to_end_on_mesh_files() {
    // Three closed boxes of different proportions as the mesh folder.
    let boxes = [[1.0, 1.0, 1.0], [2.0, 1.0, 0.5], [0.4, 1.5, 0.8]];
    let p = Project::new();
    for (i, [x, y, z]) in boxes.iter().enumerate() {
        let mut obj = String::new();
        for k in 0..8 {
            let c = |bit: usize, s: f64| if k & bit != 0 { s } else { 0.0 };
            obj.push_str(&format!("v {} {} {}\n", c(1, *x), c(2, *y), c(4, *z)));
        }
        // Outward-wound quads (1-based corners: bit 0 = x, bit 1 = y, bit 2 = z), as triangles.
        let quads =
            [[1, 3, 4, 2], [5, 6, 8, 7], [1, 2, 6, 5], [3, 7, 8, 4], [1, 5, 7, 3], [2, 4, 8, 6]];
        for [a, b, c, d] in quads {
            obj.push_str(&format!("f {a} {b} {c}\nf {a} {c} {d}\n"));
        }
        p.file(&format!("kit/box{i}.obj"), &obj);
    }
    run_tiny(&p, "components.yaml", &tiny_settings(&["meshes.path=kit"]), "results/components");
}
