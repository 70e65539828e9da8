//! The shipped pipelines in `pipelines/`: `pipeline check` accepts every one (and every recorded
//! experiment's `docs/results/*/pipeline.yaml`), and a tiny variant of each (shrunk with `--set`)
//! runs end to end.

use std::path::Path;
use std::process::Command;

use arrow::array::Array;

use crate::report;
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
    assert_eq!(
        names,
        [
            "components.yaml",
            "grasp.yaml",
            "quick-seeds.yaml",
            "quick-variants-components.yaml",
            "quick-variants.yaml",
            "quick.yaml",
            "video-data.yaml",
            "video-quick.yaml",
            "video.yaml",
            "visuomotor-quick.yaml",
            "visuomotor.yaml"
        ]
    );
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

/// The grasp pipelines' quality settings for tiny runs: 8 prior objects, 2 grasps × 3 samples
/// (both branches are `pg_finetune` with a grasp quality).
const TINY_GRASP: [&str; 9] = [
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

/// Copies the shipped pipeline `file` into `p` and runs it, shrunk by `sets`, twice: the first
/// run makes every output, the second executes nothing.
/// Runs `file` in `p` with `--set` for each of `sets`, twice: the first run runs every stage
/// (their number is returned), the second runs none.
fn runs_then_cached(p: &Project, file: &str, sets: &[String]) -> usize {
    let mut args = vec!["run", file, "--json"];
    for s in sets {
        args.extend(["--set", s.as_str()]);
    }
    let first = p.run(&args);
    assert_eq!(first.code, 0, "{file}: {}\n{}", first.stderr, first.stdout);
    let ran = first.with_status("ran").len();
    assert_eq!(ran, first.statuses().len(), "{file}: {}", first.stdout);
    let second = p.run(&args);
    assert_eq!(second.code, 0, "{file}: {}", second.stderr);
    assert!(second.with_status("ran").is_empty(), "{file} second run: {}", second.stdout);
    ran
}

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
    let curves = std::fs::read(p.join(&format!("{results}/curves.png"))).unwrap();
    assert_eq!(&curves[..8], b"\x89PNG\r\n\x1a\n");
    // The report of the run: every stage fresh, every figure inline, the logs as curves.
    let mut report_args: Vec<&str> = vec![file];
    report_args.extend(sets.iter().map(String::as_str));
    let r = report::check(p, &report_args);
    assert!(r.states.values().all(|s| s == "fresh"), "{file}: {:?}", r.states);
    let alts: Vec<&str> = r.images.iter().map(|(alt, ..)| alt.as_str()).collect();
    for figure in ["hist.figure", "render_pg.figure", "render_plain.figure", "curves.figure"] {
        assert!(alts.contains(&figure), "{file}: no {figure} in {alts:?}");
    }
    for log in ["gan.log", "pg.log", "plain.log"] {
        assert!(alts.contains(&format!("training curves of {log}").as_str()), "{file}: {log}");
    }
    assert!(r.texts["stats"].contains("2 rows × 10 columns"), "{}", r.texts["stats"]);
    assert!(r.bytes < 5 << 20, "{file}: the report is {} bytes", r.bytes);
}

#[test]
fn tiny_grasp_and_quick_pipelines_run_end_to_end() {
    run_tiny(&Project::new(), "grasp.yaml", &tiny_settings(&TINY_GRASP), "results/grasp");
    run_tiny(&Project::new(), "quick.yaml", &tiny_settings(&TINY_GRASP), "results/quick");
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

#[test]
fn tiny_quick_seeds_pipeline_compares_over_its_seeds() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let p = Project::new();
    let file = "quick-seeds.yaml";
    p.file(file, &std::fs::read_to_string(root.join("pipelines").join(file)).unwrap());
    let mut settings = TINY_GRASP.to_vec();
    settings.push("effect.bootstrap=200");
    let sets = tiny_settings(&settings);
    let mut args: Vec<&str> = vec!["run", file, "--json"];
    args.extend(sets.iter().map(String::as_str));
    let first = p.run(&args).ok();
    // prior, then 3 instances of each of the 10 stages that follow gan, then the comparison (a
    // tiny GAN can give two instances identical samples, whose downstream keys then coincide;
    // with every tiny quality equal, `pg` and `plain` make the same checkpoint, so one branch's
    // samples and scores are cached).
    assert_eq!(first.statuses().len(), 1 + 3 * 10 + 1, "{}", first.stdout);
    assert!(first.with_status("ran").len() >= 2 + 3 * 6, "{}", first.stdout);
    assert!(first.statuses().values().all(|s| s == "ran" || s == "cached"));
    assert!(p.run(&args).ok().with_status("ran").is_empty());
    let table = read_table(&p.join("results/quick-seeds/compare.parquet"));
    assert_eq!(table.num_rows(), 4, "3 replicates and the pooled row");
    let png = std::fs::read(p.join("results/quick-seeds/forest.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let scores = read_table(&p.join("results/quick-seeds/scores_pg.parquet"));
    assert_eq!(scores.num_rows(), 9);
    assert!(scores.column_by_name("seed").is_some());
    assert!(p.join("results/quick-seeds/log_pg_3.parquet").exists());
    assert!(p.join("results/quick-seeds/curves_2.png").exists());
    // The report puts the comparison first, then the instances of each stage together.
    let mut report_args = vec![file];
    report_args.extend(sets.iter().map(String::as_str));
    let r = report::check(&p, &report_args);
    assert_eq!(r.order.len(), 32);
    assert_eq!(r.order[..2], ["effect", "prior"]);
    assert_eq!(r.order[2..5], ["gan@seed=1", "gan@seed=2", "gan@seed=3"]);
    assert!(r.states.values().all(|s| s == "fresh"), "{:?}", r.states);
    let alts: Vec<&str> = r.images.iter().map(|(alt, ..)| alt.as_str()).collect();
    assert!(alts.contains(&"effect.figure"), "{alts:?}");
    assert!(alts.contains(&"curves@seed=3.figure"), "{alts:?}");
    assert!(r.texts["effect"].contains("4 rows"), "{}", r.texts["effect"]);
    let html = std::fs::read_to_string(p.join("report.html")).unwrap();
    assert!(
        html.contains("<h2>gan <span class=\"kind\">train_gan · 3 instances over seed</span></h2>")
    );
    assert!(html.find("Comparisons").unwrap() < html.find("Every stage").unwrap());
}

#[test]
fn tiny_video_data_pipeline_runs_end_to_end_twice() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let p = Project::new();
    let file = "video-data.yaml";
    p.file(file, &std::fs::read_to_string(root.join("pipelines").join(file)).unwrap());
    let sets = ["train.sequences=2", "test_seen.sequences=2", "test_novel.sequences=2"];
    let sets: Vec<String> = sets
        .iter()
        .chain(&["train.length=3", "test_seen.length=3", "test_novel.length=3"])
        .map(|s| s.to_string())
        .collect();
    assert_eq!(runs_then_cached(&p, file, &sets), 3);
    for split in ["train", "test_seen", "test_novel"] {
        let t = read_table(&p.join(&format!("results/video/frames_{split}.parquet")));
        assert_eq!(t.num_rows(), 6, "{split}");
        let columns: Vec<&str> =
            t.schema_ref().fields().iter().map(|f| f.name().as_str()).collect();
        assert_eq!(columns, ["seq_id", "t", "split", "image", "state", "action", "objects"]);
        assert_eq!(t.schema_ref().metadata()["split"], split);
    }
}

/// The video system's quick pipeline, shrunk to seconds (3 training and 2 test sequences of 20
/// frames, networks of width 1/16, two iterations at batch 2), twice: the first run makes every
/// output, the second runs nothing. The metrics hold every model and the identity baseline at
/// every step; the predicted states and the probes are there.
#[test]
fn tiny_video_quick_pipeline_runs_end_to_end_twice() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let p = Project::new();
    let file = "video-quick.yaml";
    p.file(file, &std::fs::read_to_string(root.join("pipelines").join(file)).unwrap());
    let mut sets: Vec<String> = Vec::new();
    for (stage, n) in [("train", 3), ("test_seen", 2), ("test_novel", 2)] {
        sets.extend([format!("{stage}.sequences={n}"), format!("{stage}.length=20")]);
    }
    for stage in ["single", "single_l2", "cdna", "cdna_l2", "dna"] {
        for kv in ["iterations=2", "batch_size=2", "width=0.0625"] {
            sets.push(format!("{stage}.{kv}"));
        }
    }
    runs_then_cached(&p, file, &sets);
    let metrics = |name: &str| read_table(&p.join(&format!("results/video-quick/{name}.parquet")));
    let rows = |t: &arrow::record_batch::RecordBatch| -> Vec<(String, String, u16)> {
        use arrow::array::AsArray;
        let model = t.column_by_name("model").unwrap().as_string::<i32>();
        let probe = t.column_by_name("probe").unwrap().as_string::<i32>();
        let step = t.column_by_name("step").unwrap().as_primitive::<arrow::datatypes::UInt16Type>();
        (0..t.num_rows())
            .map(|i| (model.value(i).to_string(), probe.value(i).to_string(), step.value(i)))
            .collect()
    };
    let single = rows(&metrics("metrics_single"));
    for step in 1..=6u16 {
        for (model, probe) in [
            ("identity", "true"),
            ("single_dna", "true"),
            ("single_dna", "reversed"),
            ("single_dna", "double"),
            ("single_dna_l2", "true"),
        ] {
            assert!(
                single.contains(&(model.into(), probe.into(), step)),
                "{model} {probe} {step}: {single:?}"
            );
        }
    }
    let multi = rows(&metrics("metrics_multi"));
    for model in ["identity", "multi_cdna", "multi_cdna_l2", "multi_dna"] {
        let steps: Vec<u16> = multi.iter().filter(|r| r.0 == model).map(|r| r.2).collect();
        assert_eq!(steps, [1, 2, 3, 4], "{model}: {multi:?}");
    }
    let states = read_table(&p.join("results/video-quick/states_single.parquet"));
    assert_eq!(states.num_rows(), 2 * 6 * 3, "2 sequences, 6 steps, 3 probes");
    for figure in
        ["single_curves.png", "single_strips.png", "single_probes.png", "multi_strips.png"]
    {
        let png = std::fs::read(p.join(&format!("results/video-quick/{figure}"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{figure}");
    }
    for gif in ["single_strips.gif", "multi_strips.gif"] {
        let bytes = std::fs::read(p.join(&format!("results/video-quick/{gif}"))).unwrap();
        assert_eq!(&bytes[..6], b"GIF89a", "{gif}");
    }
}

/// Issue #13's byte-identity: the shipped plain branch (`pg_finetune` with `weights: constant`),
/// run by the engine with 1 and with 2 worker threads, makes the checkpoint of the unweighted
/// loop −(1/m) Σ log D(G(z)) (the weighting code bypassed), computed here through the `gan`
/// crate from the `gan` stage's checkpoint and the prior. (The kind it replaces, `train_gan`
/// resumed, is another loop, D first and gated, so no byte-identity with it exists; no shipped
/// pipeline runs it as the plain branch any more.)
#[test]
fn the_plain_branch_is_the_unweighted_finetune_at_any_thread_count() {
    use gan::{Checkpoint, Dataset, PgOptions, PgState, TrainConfig, Trainer, Weights};
    use stages::artifacts::voxels::Voxels;

    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("pipelines/quick.yaml")).unwrap();
    let seed: u64 = text
        .lines()
        .find_map(|l| l.strip_prefix("seed: "))
        .expect("quick.yaml sets its seed")
        .trim()
        .parse()
        .unwrap();
    let mut extra = TINY_GRASP.to_vec();
    extra.push("plain.iterations=3");
    let sets = tiny_settings(&extra);
    let export = |p: &Project, artifact: &str, out: &str| {
        let mut args = vec!["export", "quick.yaml", artifact, "-o", out];
        args.extend(sets.iter().map(String::as_str));
        p.run(&args).ok();
        p.join(out)
    };
    let mut checkpoints = Vec::new();
    for jobs in ["1", "2"] {
        let p = Project::new();
        p.file("quick.yaml", &text);
        let mut args = vec!["run", "quick.yaml", "--json", "--only", "plain", "--jobs", jobs];
        args.extend(sets.iter().map(String::as_str));
        p.run(&args).ok();
        let plain = std::fs::read(export(&p, "plain.checkpoint", "plain.safetensors")).unwrap();
        let gan = std::fs::read(export(&p, "gan.checkpoint", "gan.safetensors")).unwrap();
        let prior = read_table(&export(&p, "prior.voxels", "prior.parquet"));
        checkpoints.push((plain, gan, prior));
    }
    let (plain, gan, prior) = &checkpoints[0];
    assert!(*plain == checkpoints[1].0, "1 and 2 worker threads make different checkpoints");

    let Voxels::Occupancy { resolution, grids } = Voxels::from_table(prior).unwrap() else {
        panic!("the CSG prior is occupancy grids");
    };
    let densities: Vec<f32> =
        grids.iter().flat_map(|(_, g)| g.as_slice().iter().map(|&b| b as u8 as f32)).collect();
    let data = Dataset::from_densities(resolution, densities).unwrap();
    let ck = Checkpoint::from_bytes(gan).unwrap();
    // The stage's optimizer settings as quick.yaml and the tiny settings give them.
    let config = TrainConfig { batch_size: 2, lr_g: 0.001, lr_d: 0.0002, ..TrainConfig::default() };
    let mut t = Trainer::from_checkpoint(&ck, seed, &config, gan::Device::Cpu).unwrap();
    let opts = PgOptions { weights: Weights::Bypass, ..PgOptions::default() };
    let mut state = PgState::default();
    for _ in 0..3 {
        t.pg_step(&data, &config, &opts, &mut state, &|_, _| 0.0).unwrap();
    }
    let oracle = t.checkpoint().unwrap().to_bytes().unwrap();
    assert_eq!(Checkpoint::from_bytes(plain).unwrap().iteration, ck.iteration + 3);
    assert!(*plain == oracle, "the plain branch is not the unweighted loop");
}

#[test]
fn tiny_visuomotor_quick_pipeline_runs_end_to_end_twice() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let p = Project::new();
    let file = "visuomotor-quick.yaml";
    p.file(file, &std::fs::read_to_string(root.join("pipelines").join(file)).unwrap());
    let mut sets: Vec<String> =
        ["demos.tasks=[pick]", "demos.objects=[box, ball]", "demos.colours=[red]"]
            .map(String::from)
            .to_vec();
    for stage in ["vaegan", "vaegan_none"] {
        sets.extend(["iterations=2", "batch_size=4", "latent=8"].map(|kv| format!("{stage}.{kv}")));
    }
    for stage in ["motor", "motor_none", "motor_bilstm"] {
        sets.extend(
            ["iterations=2", "batch_size=2", "layers=1", "hidden=8", "components=2"]
                .map(|kv| format!("{stage}.{kv}")),
        );
    }
    sets.extend(
        ["sampler.iterations=1", "sampler.episodes=2", "sampler.objects=[box]"].map(String::from),
    );
    for stage in ["success", "success_none", "success_bilstm", "success_rl", "success_expert"] {
        sets.extend(
            ["episodes=1", "tasks=[pick]", "objects=[box]", "conditions=[benign, physical]"]
                .map(|kv| format!("{stage}.{kv}")),
        );
    }
    runs_then_cached(&p, file, &sets);
    use arrow::array::AsArray;
    for (name, policy) in [
        ("success_teacher", "learned"),
        ("success_none", "learned"),
        ("success_rl", "learned"),
        ("success_expert", "expert"),
    ] {
        let t = read_table(&p.join(&format!("results/visuomotor-quick/{name}.parquet")));
        // One task, one object, two conditions, one episode (one colour) each.
        assert_eq!(t.num_rows(), 2, "{name}");
        let policies = t.column_by_name("policy").unwrap().as_string::<i32>();
        assert!(policies.iter().all(|p| p == Some(policy)), "{name}");
    }
    let expert = read_table(&p.join("results/visuomotor-quick/success_expert.parquet"));
    let successes =
        expert.column_by_name("successes").unwrap().as_primitive::<arrow::datatypes::UInt32Type>();
    assert_eq!(
        successes.values().iter().sum::<u32>(),
        2,
        "the expert picks the box in both conditions"
    );
    // The figures decode: 8 frames of 32×32 at scale 3 over the frames and both VAE-GANs' two
    // rows; one panel per condition of the success bars; six loss panels.
    let size = |name: &str| {
        report::png_size(
            &std::fs::read(p.join(&format!("results/visuomotor-quick/{name}"))).unwrap(),
        )
    };
    let (w, h) = size("reconstructions.png");
    assert_eq!(w, 2 * 8 + 150 + 8 * 96 + 7 * 4, "{w}x{h}");
    assert!(h > 6 * 96, "{w}x{h}");
    let (w, h) = size("success.png");
    assert!(w == 960 && h > 2 * 260, "{w}x{h}");
    let (w, h) = size("curves.png");
    assert!(w == 960 && h > 6 * 220, "{w}x{h}");
    assert!(p.join("results/visuomotor-quick/success.svg").exists());
}
