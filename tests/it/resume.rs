//! Interrupted stages resume: a stage that saves its state (the test kind `sleep`, and the real
//! training kinds `train_gan` and `pg_finetune`) continues after a SIGKILL from its last save,
//! gives the outputs of an uninterrupted run byte for byte and leaves no state behind; `--force`
//! starts over; `gc` removes the states of keys that no pipeline computes.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::Stdio;

use serde_json::Value;

use crate::support::{command, Project, Run};

/// A source and a `sleep` of ten steps of `ms / 10` milliseconds each; runs save after every
/// step (`--save-every 0`). The steps are long enough that a loaded machine still kills the run
/// well before its end.
fn pipeline(ms: u64) -> String {
    format!(
        "name: resume\nseed: 1\nstages:\n  c:\n    kind: constant\n    with: {{ value: 2, rows: 4 }}\n  s:\n    kind: sleep\n    inputs: {{ input: c.value }}\n    with: {{ ms: {ms} }}\noutputs:\n  s.output: out/s.parquet\n"
    )
}

fn partials(p: &Project) -> Vec<PathBuf> {
    match std::fs::read_dir(p.join(".pipeline/partial")) {
        Ok(items) => items.map(|i| i.unwrap().path()).collect(),
        Err(_) => Vec::new(),
    }
}

/// Starts `pipeline run p.yaml --save-every 0` and kills it (SIGKILL) once stage `s` has done
/// `steps` steps.
fn kill_after(p: &Project, steps: u64) {
    kill_in(p, "s", steps);
}

/// Starts `pipeline run p.yaml --save-every 0` and kills it (SIGKILL) once `stage` has reported
/// `steps` steps of progress; returns the events it printed until then.
fn kill_in(p: &Project, stage: &str, steps: u64) -> Vec<Value> {
    let mut child = command(p.path())
        .args(["run", "p.yaml", "--json", "-q", "--save-every", "0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut seen = Vec::new();
    for line in BufReader::new(child.stdout.take().unwrap()).lines() {
        let e: Value = serde_json::from_str(&line.unwrap()).unwrap();
        assert_ne!(e["event"], "summary", "the run ended before it was killed: {e}");
        let done =
            e["event"] == "progress" && e["stage"] == stage && e["done"].as_u64() >= Some(steps);
        seen.push(e);
        if done {
            break;
        }
    }
    child.kill().unwrap();
    child.wait().unwrap();
    seen
}

fn messages(r: &Run, stage: &str) -> Vec<String> {
    r.events()
        .into_iter()
        .filter(|e| e["event"] == "message" && e["stage"] == stage)
        .map(|e| e["text"].as_str().unwrap().to_string())
        .collect()
}

/// A tiny GAN trained on a tiny prior, then finetuned: both training stages save after every
/// iteration under `--save-every 0`.
const TRAINING: &str = "\
name: resume-training
seed: 5
stages:
  prior:
    kind: csg_prior
    with: { count: 8, resolution: 32, cylinders: 2 }
  gan:
    kind: train_gan
    inputs: { data: prior.voxels }
    with: { iterations: 40, batch_size: 2, z_dim: 4, g_widths: [4, 4, 4], d_widths: [4, 4, 4], mbd_kernels: 2, mbd_kernel_dim: 2 }
  pg:
    kind: pg_finetune
    inputs: { checkpoint: gan.checkpoint, data: prior.voxels }
    with: { iterations: 40, batch_size: 2, quality: { kind: occupancy } }
outputs:
  gan.checkpoint: out/gan.safetensors
  gan.log: out/gan_log.parquet
  pg.checkpoint: out/pg.safetensors
  pg.log: out/pg_log.parquet
";

/// The iteration count of a training stage's "resuming an interrupted run after K of N
/// iterations" message.
fn resumed_iterations(r: &Run, stage: &str) -> Option<u64> {
    messages(r, stage).iter().find_map(|m| {
        m.strip_prefix("resuming an interrupted run after ")?.split(' ').next()?.parse().ok()
    })
}

#[test]
fn killed_training_stages_resume_and_end_byte_identical() {
    let clean = Project::new();
    clean.file("p.yaml", TRAINING);
    let want = clean.run(&["run", "p.yaml", "--json", "-q"]).ok().outputs();
    let files = ["gan.safetensors", "gan_log.parquet", "pg.safetensors", "pg_log.parquet"];
    let read = |p: &Project, f: &str| std::fs::read(p.join(&format!("out/{f}"))).unwrap();

    let p = Project::new();
    p.file("p.yaml", TRAINING);
    // Killed during the GAN's training, then again during the finetune.
    kill_in(&p, "gan", 12);
    assert_eq!(partials(&p).len(), 1, "the killed GAN left its state");
    let seen = kill_in(&p, "pg", 12);
    let resumed_gan = seen
        .iter()
        .filter(|e| e["event"] == "message" && e["stage"] == "gan")
        .find_map(|e| e["text"].as_str().filter(|t| t.starts_with("resuming")))
        .expect("the second run resumes the GAN");
    assert!(resumed_gan.ends_with(" of 40 iterations"), "{resumed_gan}");
    assert_eq!(partials(&p).len(), 1, "the killed finetune left its state");

    let r = p.run(&["run", "p.yaml", "--json", "-q", "--save-every", "0"]).ok();
    let after = resumed_iterations(&r, "pg").expect("the third run resumes the finetune");
    assert!((11..40).contains(&after), "resumed after {after} iterations");
    assert_eq!(r.statuses()["gan"], "cached");
    assert_eq!(r.outputs(), want, "resumed training gives an uninterrupted run's outputs");
    for f in files {
        assert!(read(&p, f) == read(&clean, f), "{f} differs from the uninterrupted run's");
    }
    assert!(partials(&p).is_empty(), "the state goes once the outputs are stored");
}

/// The step count of a "resuming after K of 10 steps" message.
fn resumed_after(r: &Run) -> Option<u64> {
    messages(r, "s")
        .iter()
        .find_map(|m| m.strip_prefix("resuming after ")?.split(' ').next()?.parse().ok())
}

#[test]
fn a_killed_stage_resumes_from_its_last_save_with_the_same_outputs() {
    let clean = Project::new();
    clean.file("p.yaml", &pipeline(4000));
    let want = clean.run(&["run", "p.yaml", "--json", "-q"]).ok().outputs();

    let p = Project::new();
    p.file("p.yaml", &pipeline(4000));
    kill_after(&p, 3);
    assert_eq!(partials(&p).len(), 1, "the killed stage left its state");
    let verify = p.run(&["verify"]).ok();
    assert!(verify.stdout.contains(" entries, 1 partial states\n"), "{}", verify.stdout);
    assert!(verify.stdout.trim_end().ends_with("clean"), "{}", verify.stdout);
    let status = p.run(&["status", "p.yaml"]).ok();
    assert!(
        status.stdout.contains("stale  s: never run; an interrupted run saved its state"),
        "{}",
        status.stdout
    );
    let r = p.run(&["run", "p.yaml", "--json", "-q", "--save-every", "0"]).ok();
    let after = resumed_after(&r).expect("the rerun resumes");
    // Step 3 is reported before it is saved, so the kill may land between the two.
    assert!((2..10).contains(&after), "resumed after {after} steps");
    assert_eq!(r.statuses()["s"], "ran");
    assert_eq!(r.outputs(), want, "a resumed run gives an uninterrupted run's outputs");
    assert!(partials(&p).is_empty(), "the state goes once the outputs are stored");
    let again = p.run(&["run", "p.yaml", "--json", "-q"]).ok();
    assert!(again.with_status("ran").is_empty(), "{}", again.stdout);
}

#[test]
fn force_starts_over_and_gc_removes_states_no_pipeline_needs() {
    let p = Project::new();
    p.file("p.yaml", &pipeline(4000));
    kill_after(&p, 2);
    assert_eq!(partials(&p).len(), 1);
    let r = p.run(&["run", "p.yaml", "--json", "-q", "--force", "s"]).ok();
    assert_eq!(resumed_after(&r), None, "--force ignores the saved state: {:?}", messages(&r, "s"));
    assert!(partials(&p).is_empty());

    // An interrupted run of other parameters: gc keeps its state while the file still asks
    // for them, and removes it once the file changes.
    p.file("p.yaml", &pipeline(5000));
    kill_after(&p, 2);
    let kept = p.run(&["gc", "p.yaml"]).ok();
    assert!(kept.stdout.contains(" 0 partial states"), "{}", kept.stdout);
    assert_eq!(partials(&p).len(), 1);
    p.file("p.yaml", &pipeline(4000));
    let gc = p.run(&["gc", "p.yaml"]).ok();
    assert!(gc.stdout.contains(" 1 partial states"), "{}", gc.stdout);
    assert!(partials(&p).is_empty());
}
