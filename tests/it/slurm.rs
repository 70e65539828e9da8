//! `--executor slurm` against a real one-node Slurm (see `services.rs`): the same outputs as a
//! local run, byte for byte, with fan-outs as job arrays and no job for a cached stage; a failed
//! job named with its id and output; a job cancelled with `scancel`; a controller killed hard
//! that reattaches instead of submitting again; Ctrl-C cancelling the run's jobs.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::services::slurm;
use crate::support::{command, fan_pipeline, Project, Run, FAN_FILES};

/// The fan-out of four `add`s (see `support::fan_pipeline`).
fn fan() -> String {
    fan_pipeline(&[1, 2, 3, 4])
}

fn on_slurm(p: &Project, args: &[&str]) -> Command {
    let mut c = command(p.path());
    c.env("SLURM_CONF", &slurm().conf).args(args).args(["--executor", "slurm"]);
    c
}

fn run_slurm(p: &Project, args: &[&str]) -> Run {
    let out = on_slurm(p, args).output().unwrap();
    Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

/// The texts of `message` events, by stage.
fn messages(r: &Run) -> Vec<(String, String)> {
    r.events()
        .iter()
        .filter(|e| e["event"] == "message")
        .map(|e| (e["stage"].as_str().unwrap().into(), e["text"].as_str().unwrap().into()))
        .collect()
}

/// The stages of the `submitted as slurm job …` messages in `--json` output, skipping a last
/// line cut short by a kill.
fn submissions(stdout: &str) -> Vec<String> {
    stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|e| e["event"] == "message")
        .filter(|e| e["text"].as_str().is_some_and(|t| t.starts_with("submitted as slurm job ")))
        .map(|e| e["stage"].as_str().unwrap().to_string())
        .collect()
}

fn read(p: &Project, path: &str) -> Vec<u8> {
    std::fs::read(p.join(path)).unwrap_or_else(|e| panic!("{path}: {e}"))
}

#[test]
fn a_pipeline_on_slurm_matches_a_local_run() {
    let local = Project::new();
    local.file("p.yaml", &fan());
    let here = local.run(&["run", "p.yaml", "--json"]).ok();
    let cluster = Project::new();
    cluster.file("p.yaml", &fan());
    let there = run_slurm(&cluster, &["run", "p.yaml", "--json"]).ok();
    assert_eq!(here.keys(), there.keys());
    assert_eq!(here.outputs(), there.outputs());
    for f in FAN_FILES {
        assert_eq!(read(&local, f), read(&cluster, f), "{f}");
    }
    // The four instances of `d`, ready together, went out as one array of four tasks.
    let submitted: Vec<String> =
        messages(&there).into_iter().filter(|(s, _)| s.starts_with("d@")).map(|(_, t)| t).collect();
    assert_eq!(submitted.len(), 4, "{submitted:?}");
    let arrays: std::collections::BTreeSet<&str> = submitted
        .iter()
        .map(|t| t.trim_start_matches("submitted as slurm job ").split('_').next().unwrap())
        .collect();
    assert_eq!(arrays.len(), 1, "{submitted:?}");
    // Again: everything cached, no job submitted.
    let again = run_slurm(&cluster, &["run", "p.yaml", "--json"]).ok();
    assert!(again.with_status("ran").is_empty(), "{}", again.stdout);
    assert!(messages(&again).is_empty(), "{:?}", messages(&again));
}

#[test]
fn a_failed_job_is_named_with_its_id_and_output() {
    let p = Project::new();
    p.file(
        "p.yaml",
        "name: f\nstages:\n  c: { kind: constant }\n  bad: { kind: fail, inputs: { input: c.value }, with: { message: out of cheese } }\n  after: { kind: add, inputs: { a: bad.value } }\n",
    );
    let r = run_slurm(&p, &["run", "p.yaml", "--json"]);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert_eq!(r.statuses()["bad"], "failed");
    assert_eq!(r.statuses()["after"], "skipped");
    assert!(
        r.stderr.contains("error: stage `bad` (kind `fail`) failed: slurm job ")
            && r.stderr.contains("the fail stage gave up: out of cheese"),
        "{}",
        r.stderr
    );
}

/// The files the controller keeps for each job (`<cache>-slurm/jobs/KEY.*`).
fn job_files(p: &Project, ext: &str) -> Vec<std::path::PathBuf> {
    let dir = p.join(".pipeline-slurm/jobs");
    let Ok(items) = std::fs::read_dir(dir) else { return Vec::new() };
    items.map(|e| e.unwrap().path()).filter(|p| p.to_string_lossy().ends_with(ext)).collect()
}

fn wait_for(what: &str, mut ready: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ready() {
        assert!(start.elapsed() < Duration::from_secs(120), "waited two minutes for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

const SLOW: &str = "name: slow\nstages:\n  c: { kind: constant }\n  s: { kind: sleep, inputs: { input: c.value }, with: { ms: 4000 } }\n  t: { kind: text, inputs: { input: s.output }, with: { text: slept } }\noutputs:\n  t.file: out/slept.txt\n";

/// What a local run of `text` writes to `out/slept.txt`.
fn slept_locally(text: &str) -> Vec<u8> {
    let local = Project::new();
    local.file("p.yaml", text);
    local.run(&["run", "p.yaml"]).ok();
    read(&local, "out/slept.txt")
}

fn spawn_slurm(p: &Project) -> Child {
    on_slurm(p, &["run", "p.yaml", "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn finish(child: Child) -> Run {
    let out = child.wait_with_output().unwrap();
    Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

/// The key (file stem) of the sleep stage's job, once its job file is written.
fn sleep_key(p: &Project) -> Option<String> {
    job_files(p, ".job.json").into_iter().find_map(|f| {
        let text = std::fs::read_to_string(&f).ok()?;
        let job: Value = serde_json::from_str(&text).ok()?;
        (job["job"]["key_document"]["kind"] == "sleep").then(|| {
            f.file_name().unwrap().to_string_lossy().trim_end_matches(".job.json").to_string()
        })
    })
}

/// Waits until the sleep stage's job has `ext` (`id`, `started`) and returns its Slurm id.
fn sleep_job(p: &Project, ext: &str) -> String {
    let jobs = p.join(".pipeline-slurm/jobs");
    let mut key = None;
    wait_for(&format!("the sleep job's {ext}"), || {
        key = sleep_key(p).filter(|k| {
            jobs.join(format!("{k}.{ext}")).exists() && jobs.join(format!("{k}.id")).exists()
        });
        key.is_some()
    });
    let id = jobs.join(format!("{}.id", key.unwrap()));
    std::fs::read_to_string(id).unwrap().trim().to_string()
}

#[test]
fn a_killed_controller_reattaches_instead_of_submitting_again() {
    let p = Project::new();
    p.file("p.yaml", SLOW);
    let mut first = spawn_slurm(&p);
    let id = sleep_job(&p, "id");
    first.kill().unwrap(); // SIGKILL: no chance to cancel anything
    let killed = finish(first);
    assert!(slurm().queue().contains(&id), "the job should outlive its controller");
    let second = run_slurm(&p, &["run", "p.yaml", "--json"]).ok();
    let texts = messages(&second);
    assert!(
        texts.contains(&("s".to_string(), format!("reattached to slurm job {id}"))),
        "{texts:?}"
    );
    // Over both controllers, each stage (one key each) went to Slurm at most once: `c` and
    // `s` by the first, `t` by the second.
    let mut submitted: Vec<String> = submissions(&killed.stdout);
    submitted.extend(submissions(&second.stdout));
    submitted.sort();
    assert_eq!(submitted, ["c", "s", "t"], "{}\n{}", killed.stdout, second.stdout);
    assert_eq!(read(&p, "out/slept.txt"), slept_locally(SLOW));
    assert!(job_files(&p, ".id").is_empty());
}

#[test]
fn a_job_cancelled_with_scancel_fails_its_stage_and_a_rerun_completes() {
    let p = Project::new();
    p.file("p.yaml", SLOW);
    let child = spawn_slurm(&p);
    let id = sleep_job(&p, "started");
    slurm().command("scancel", &[&id]);
    let r = finish(child);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert_eq!(r.statuses()["s"], "failed");
    assert!(r.stderr.contains(&format!("slurm job {id} ended CANCELLED")), "{}", r.stderr);
    let again = run_slurm(&p, &["run", "p.yaml", "--json"]).ok();
    assert_eq!(again.statuses()["s"], "ran");
    assert_eq!(read(&p, "out/slept.txt"), slept_locally(SLOW));
}

#[test]
fn ctrl_c_cancels_the_runs_jobs() {
    let p = Project::new();
    p.file("p.yaml", &SLOW.replace("4000", "60000"));
    let child = spawn_slurm(&p);
    let id = sleep_job(&p, "started");
    let status = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(status.success());
    let r = finish(child);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(
        r.stderr.contains(&format!("interrupted: slurm job {id} was cancelled")),
        "{}",
        r.stderr
    );
    wait_for("the job to leave the queue", || !slurm().queue().contains(&id));
    let summary: Value = r.summary();
    assert_eq!(summary["ok"], false);
}
