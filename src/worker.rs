//! `pipeline worker JOBFILE`: runs one stage job on a cluster node, against the cache the job
//! file names (a folder every node sees), through the same `engine::execute` as a local run.
//!
//! The controller and the worker talk through files beside the job file (see [`Files`]):
//! the worker writes `KEY.started` once it holds the key's lease and `KEY.result.json` (written
//! atomically) when it ends; its stdout and stderr go to the Slurm output file, whose tail the
//! controller shows when the job fails. A job array runs `pipeline worker --list LIST`, each
//! task picking line `$SLURM_ARRAY_TASK_ID` of the list.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context as _, Result};
use cache::{Cache, Digest, Layered, Remote, Store};
use engine::exec::JobEnv;
use engine::{Job, JobOutcome, NoProgress, Registry, Status};
use serde::{Deserialize, Serialize};

use crate::{exit, Usage};

/// What a job file holds: the cache to run against and the job.
#[derive(Debug, Serialize, Deserialize)]
pub struct WorkerJob {
    /// The cache folder, absolute (it must be the same folder on every node).
    pub cache_dir: PathBuf,
    /// The remote cache behind it (`s3://bucket/prefix`), if the run has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remote: Option<String>,
    pub job: Job,
}

/// How a worker's job ended, as the controller reads it back.
#[derive(Debug, Serialize, Deserialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum WorkerResult {
    Done { ran: bool, outputs: BTreeMap<String, Digest> },
    Failed { chain: Vec<String> },
    Undecodable { port: String, chain: Vec<String> },
    BadInput { input: String, digest: Digest, path: String },
    Fatal { error: String },
}

impl WorkerResult {
    /// The outcome for the scheduler (a store failure on the node fails only this stage).
    pub fn into_outcome(self, key: Digest) -> JobOutcome {
        match self {
            WorkerResult::Done { ran, outputs } => {
                let status = if ran { Status::Ran } else { Status::Cached };
                JobOutcome::Done { key, status, outputs }
            }
            WorkerResult::Failed { chain } => JobOutcome::Failed { key, chain },
            WorkerResult::Undecodable { port, chain } => {
                JobOutcome::Undecodable { key, port, chain }
            }
            WorkerResult::BadInput { input, digest, path } => {
                JobOutcome::BadInput { input, digest, path }
            }
            WorkerResult::Fatal { error } => {
                JobOutcome::Failed { key, chain: vec!["the worker's cache failed".into(), error] }
            }
        }
    }
}

/// The files of one job in the controller's folder, named by the job's key.
pub struct Files {
    pub job: PathBuf,
    pub started: PathBuf,
    pub result: PathBuf,
    /// The Slurm job id (`123`, or `123_4` for a task of an array).
    pub id: PathBuf,
}

impl Files {
    pub fn new(dir: &Path, key: &Digest) -> Files {
        let at = |ext: &str| dir.join(format!("{key}.{ext}"));
        Files {
            job: at("job.json"),
            started: at("started"),
            result: at("result.json"),
            id: at("id"),
        }
    }

    /// The files beside a job file.
    fn beside(job_file: &Path) -> Files {
        let name = job_file.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        let stem = name.strip_suffix(".job.json").unwrap_or(name);
        let dir = job_file.parent().unwrap_or(Path::new("."));
        let at = |ext: &str| dir.join(format!("{stem}.{ext}"));
        Files {
            job: job_file.to_path_buf(),
            started: at("started"),
            result: at("result.json"),
            id: at("id"),
        }
    }
}

/// `pipeline worker JOBFILE` or `pipeline worker --list LIST`.
pub fn run(registry: &Registry, file: Option<&Path>, list: Option<&Path>) -> Result<u8> {
    let job_file = match (file, list) {
        (Some(f), None) => f.to_path_buf(),
        (None, Some(list)) => {
            let index: usize =
                std::env::var("SLURM_ARRAY_TASK_ID").ok().and_then(|v| v.parse().ok()).ok_or_else(
                    || Usage("`--list` needs $SLURM_ARRAY_TASK_ID (a Slurm job array)".into()),
                )?;
            let text = std::fs::read_to_string(list)
                .with_context(|| format!("cannot read `{}`", list.display()))?;
            let line = text
                .lines()
                .nth(index)
                .ok_or_else(|| Usage(format!("`{}` has no line {index}", list.display())))?;
            PathBuf::from(line)
        }
        _ => return Err(Usage("give a job file or `--list LIST`".into()).into()),
    };
    let text = std::fs::read_to_string(&job_file)
        .with_context(|| format!("cannot read `{}`", job_file.display()))?;
    let work: WorkerJob = serde_json::from_str(&text)
        .with_context(|| format!("`{}` is not a job file", job_file.display()))?;
    let files = Files::beside(&job_file);
    let kind_name = &work.job.key_document.kind;
    let kind = registry
        .get(kind_name)
        .ok_or_else(|| Usage(format!("this build has no stage kind `{kind_name}`")))?;
    let cache = Cache::open(&work.cache_dir)
        .with_context(|| format!("cannot open the cache `{}`", work.cache_dir.display()))?;
    let store: Arc<dyn Store> = match &work.remote {
        Some(url) => Arc::new(Layered::new(cache, Remote::open(url)?)),
        None => Arc::new(cache),
    };
    let started = files.started.clone();
    let on_start = move || {
        let _ = std::fs::write(&started, b"");
    };
    let env = JobEnv { progress: Arc::new(NoProgress), on_start: &on_start };
    eprintln!("pipeline worker: {} ({kind_name}) key {}", job_file.display(), work.job.key());
    let result = match engine::execute(&work.job, kind, &store, &env) {
        JobOutcome::Done { status, outputs, .. } => {
            WorkerResult::Done { ran: status == Status::Ran, outputs }
        }
        JobOutcome::Failed { chain, .. } => WorkerResult::Failed { chain },
        JobOutcome::Undecodable { port, chain, .. } => WorkerResult::Undecodable { port, chain },
        JobOutcome::BadInput { input, digest, path } => {
            WorkerResult::BadInput { input, digest, path }
        }
        JobOutcome::Fatal(e) => {
            WorkerResult::Fatal { error: engine::exec::error_chain(&e).join(": ") }
        }
    };
    let failed = !matches!(result, WorkerResult::Done { .. });
    if let WorkerResult::Failed { chain } | WorkerResult::Undecodable { chain, .. } = &result {
        eprintln!("error: {}", chain.join(": "));
    }
    let bytes = serde_json::to_vec(&result).context("cannot write the result")?;
    engine::exec::write_atomic(&files.result, &bytes)
        .with_context(|| format!("cannot write `{}`", files.result.display()))?;
    Ok(if failed { exit::STAGE_FAILED } else { exit::OK })
}
