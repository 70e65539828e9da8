//! `--executor slurm`: each ready stage becomes a Slurm job running `pipeline worker` on its job
//! file; stages that become ready together with the same resources go out as one job array.
//!
//! The controller (this process) stays where it was started, submits jobs as their inputs
//! exist (the engine's scheduler decides when), and follows them through files the workers
//! write beside their job files (`KEY.started`, `KEY.result.json`, see [`crate::worker`]) and
//! through `squeue`; a job that leaves the queue without a result is looked up with
//! `scontrol show job` (kept for `MinJobAge` seconds). Progress and `--json` events are those
//! of a local run, plus a message per submission.
//!
//! - A stage whose entry is in the cache is reported cached without a job.
//! - Job ids are kept beside the job files (`KEY.id`): a controller killed hard leaves them,
//!   and the next run of the same pipeline reattaches to a job still queued or running (or
//!   takes the result it left) instead of submitting it again.
//! - A failed job fails its stage with the job id and the tail of its output; a job ended by a
//!   node failure or preemption is submitted once more (jobs are submitted `--no-requeue`, so
//!   that Slurm does not retry behind our back).
//! - Ctrl-C (SIGINT or SIGTERM) cancels the run's jobs with `scancel`.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use cache::{Digest, Store};
use engine::exec::{Executor, Message, Report};
use engine::spec::Resources;
use engine::{Job, JobOutcome, Plan, Status};

use crate::worker::{Files, WorkerJob, WorkerResult};

/// Where the controller keeps job files and job output, and how it calls the worker.
pub struct SlurmOptions {
    /// A folder every node sees (beside the cache by default).
    pub dir: PathBuf,
    /// The cache folder, absolute.
    pub cache_dir: PathBuf,
    /// The `pipeline` binary the nodes run.
    pub exe: PathBuf,
    /// The remote cache behind the cache folder, which the workers use too.
    pub remote: Option<String>,
}

/// How often job files are looked at, and `squeue` asked.
const POLL: Duration = Duration::from_millis(100);
const QUEUE_EVERY: Duration = Duration::from_millis(1000);
/// How long a job may be gone from the queue before its missing result counts.
const GRACE: Duration = Duration::from_secs(3);
/// Lines of a failed job's output shown with its error.
const TAIL: usize = 20;
/// Slurm states after which a job is submitted once more.
const RETRY_STATES: [&str; 3] = ["NODE_FAIL", "PREEMPTED", "BOOT_FAIL"];

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    INTERRUPTED.store(true, Ordering::SeqCst);
}

/// From now on SIGINT and SIGTERM ask the Slurm executor to cancel its jobs and stop.
pub fn catch_interrupts() {
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only stores into an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
}

struct Tracked {
    stage: usize,
    job: Job,
    id: String,
    started: bool,
    retried: bool,
    gone_since: Option<Instant>,
    submitted_at: f64,
}

/// The Slurm executor.
pub struct Slurm<'a, 'r> {
    plan: &'a Plan<'r>,
    store: &'a Arc<dyn Store>,
    options: SlurmOptions,
    start: Instant,
    queued: Vec<(usize, Job)>,
    tracked: BTreeMap<Digest, Tracked>,
    reports: VecDeque<Message>,
    last_queue: Option<Instant>,
    alive: BTreeSet<String>,
}

impl<'a, 'r> Slurm<'a, 'r> {
    pub fn new(
        plan: &'a Plan<'r>,
        store: &'a Arc<dyn Store>,
        options: SlurmOptions,
    ) -> std::io::Result<Self> {
        std::fs::create_dir_all(options.dir.join("logs"))?;
        std::fs::create_dir_all(options.dir.join("jobs"))?;
        Ok(Self {
            plan,
            store,
            options,
            start: Instant::now(),
            queued: Vec::new(),
            tracked: BTreeMap::new(),
            reports: VecDeque::new(),
            last_queue: None,
            alive: BTreeSet::new(),
        })
    }

    fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    fn files(&self, key: &Digest) -> Files {
        Files::new(&self.options.dir.join("jobs"), key)
    }

    fn say(&mut self, stage: usize, text: String) {
        self.reports.push_back(Message { stage, report: Report::Text(text) });
    }

    fn finish(&mut self, stage: usize, outcome: JobOutcome, started: f64) {
        let finished = self.now();
        let report = Report::Finished { outcome, started, finished };
        self.reports.push_back(Message { stage, report });
    }

    /// Whether the store has a complete entry for `job` (then no job is needed).
    fn cached(&self, job: &Job) -> Result<Option<BTreeMap<String, Digest>>, cache::CacheError> {
        if job.force {
            return Ok(None);
        }
        match self.store.get_entry(&job.key())? {
            Some(entry) if self.store.has_outputs(&entry)? => Ok(Some(entry.outputs)),
            _ => Ok(None),
        }
    }

    /// Submits what was queued since the last call: reattaching where a job of an earlier
    /// controller still runs, one array per group of equal resources.
    fn flush(&mut self) {
        if self.queued.is_empty() {
            return;
        }
        self.refresh_queue(true);
        let mut groups: BTreeMap<String, Vec<(usize, Job)>> = BTreeMap::new();
        for (stage, job) in std::mem::take(&mut self.queued) {
            let key = job.key();
            let files = self.files(&key);
            let earlier = std::fs::read_to_string(&files.id).ok().map(|s| s.trim().to_string());
            if let Some(id) = earlier {
                if self.alive.contains(&id) || files.result.exists() {
                    self.say(stage, format!("reattached to slurm job {id}"));
                    self.track(stage, job, id);
                    continue;
                }
            }
            let resources = &self.plan.stages[stage].resources;
            groups.entry(format!("{resources:?}")).or_default().push((stage, job));
        }
        for (_, group) in groups {
            self.submit_group(group);
        }
    }

    fn track(&mut self, stage: usize, job: Job, id: String) {
        let submitted_at = self.now();
        let t = Tracked {
            stage,
            job,
            id,
            started: false,
            retried: false,
            gone_since: None,
            submitted_at,
        };
        self.tracked.insert(t.job.key(), t);
    }

    fn submit_group(&mut self, group: Vec<(usize, Job)>) {
        let mut paths = Vec::with_capacity(group.len());
        for (stage, job) in &group {
            let files = self.files(&job.key());
            let work = WorkerJob {
                cache_dir: self.options.cache_dir.clone(),
                remote: self.options.remote.clone(),
                job: job.clone(),
            };
            let written =
                serde_json::to_vec_pretty(&work).map_err(|e| e.to_string()).and_then(|b| {
                    engine::exec::write_atomic(&files.job, &b).map_err(|e| e.to_string())
                });
            for stale in [&files.started, &files.result] {
                let _ = std::fs::remove_file(stale);
            }
            if let Err(e) = written {
                let chain = vec![format!("cannot write `{}`", files.job.display()), e];
                self.finish(*stage, JobOutcome::Failed { key: job.key(), chain }, self.now());
                return;
            }
            paths.push(files.job);
        }
        let first = group[0].0;
        let resources = self.plan.stages[first].resources.clone();
        let name = format!("pipeline-{}", self.plan.stages[first].instance_of);
        let ids = if group.len() == 1 {
            let wrap = format!("{} worker {}", quote(&self.options.exe), quote(&paths[0]));
            let log = self.options.dir.join("logs/%j.out");
            sbatch(&name, &resources, &log, None, &wrap).map(|id| vec![id])
        } else {
            let list = self.options.dir.join("jobs").join(format!("{}.list", group[0].1.key()));
            let text: String = paths.iter().map(|p| format!("{}\n", p.display())).collect();
            let wrap = format!("{} worker --list {}", quote(&self.options.exe), quote(&list));
            let log = self.options.dir.join("logs/%A_%a.out");
            std::fs::write(&list, text)
                .map_err(|e| format!("cannot write `{}`: {e}", list.display()))
                .and_then(|()| sbatch(&name, &resources, &log, Some(group.len()), &wrap))
                .map(|array| (0..group.len()).map(|i| format!("{array}_{i}")).collect())
        };
        match ids {
            Ok(ids) => {
                for ((stage, job), id) in group.into_iter().zip(ids) {
                    let _ = std::fs::write(self.files(&job.key()).id, format!("{id}\n"));
                    self.say(stage, format!("submitted as slurm job {id}"));
                    self.track(stage, job, id);
                }
            }
            Err(e) => {
                for (stage, job) in group {
                    let chain = vec!["cannot submit the slurm job".to_string(), e.clone()];
                    self.finish(stage, JobOutcome::Failed { key: job.key(), chain }, self.now());
                }
            }
        }
    }

    /// Asks `squeue` which of our jobs are queued or running (at most every second, unless
    /// `now`).
    fn refresh_queue(&mut self, now: bool) {
        if !now && self.last_queue.is_some_and(|t| t.elapsed() < QUEUE_EVERY) {
            return;
        }
        self.last_queue = Some(Instant::now());
        if let Ok(out) = Command::new("squeue").args(["-h", "-r", "-o", "%i %T"]).output() {
            if out.status.success() {
                self.alive = String::from_utf8_lossy(&out.stdout)
                    .lines()
                    .filter_map(|l| l.split_whitespace().next().map(str::to_string))
                    .collect();
            }
        }
    }

    /// Looks at every tracked job once: started markers, results, jobs gone without one.
    fn poll(&mut self) {
        self.refresh_queue(false);
        let keys: Vec<Digest> = self.tracked.keys().copied().collect();
        for key in keys {
            let files = self.files(&key);
            let Some(t) = self.tracked.get_mut(&key) else { continue };
            let stage = t.stage;
            if !t.started && files.started.exists() {
                t.started = true;
                let at = self.start.elapsed().as_secs_f64();
                self.reports.push_back(Message { stage, report: Report::Started { key, at } });
            }
            if let Some(result) = read_result(&files.result) {
                let t = self.tracked.remove(&key).expect("tracked");
                let outcome = match result.into_outcome(key) {
                    JobOutcome::Failed { key, mut chain } => {
                        chain.insert(0, format!("slurm job {}", t.id));
                        JobOutcome::Failed { key, chain }
                    }
                    other => other,
                };
                for f in [&files.id, &files.started, &files.result, &files.job] {
                    let _ = std::fs::remove_file(f);
                }
                self.finish(stage, outcome, t.submitted_at);
                continue;
            }
            let t = self.tracked.get_mut(&key).expect("tracked");
            if self.alive.contains(&t.id) {
                t.gone_since = None;
                continue;
            }
            let since = *t.gone_since.get_or_insert_with(Instant::now);
            if since.elapsed() < GRACE {
                continue;
            }
            self.gone(key);
        }
    }

    /// A job left the queue without a result: retry once after a node failure or preemption,
    /// else fail its stage with the job's state and output.
    fn gone(&mut self, key: Digest) {
        let Some(t) = self.tracked.remove(&key) else { return };
        let (state, exit) = job_state(&t.id);
        if RETRY_STATES.contains(&state.as_str()) && !t.retried {
            let stage = t.stage;
            let resources = self.plan.stages[stage].resources.clone();
            let files = self.files(&key);
            let wrap = format!("{} worker {}", quote(&self.options.exe), quote(&files.job));
            let log = self.options.dir.join("logs/%j.out");
            let name = format!("pipeline-{}", self.plan.stages[stage].instance_of);
            match sbatch(&name, &resources, &log, None, &wrap) {
                Ok(id) => {
                    let _ = std::fs::write(&files.id, format!("{id}\n"));
                    self.say(
                        stage,
                        format!(
                            "slurm job {} ended {state}; submitted again as slurm job {id}",
                            t.id
                        ),
                    );
                    let submitted_at = t.submitted_at;
                    let again = Tracked {
                        id,
                        retried: true,
                        gone_since: None,
                        started: false,
                        submitted_at,
                        ..t
                    };
                    self.tracked.insert(key, again);
                    return;
                }
                Err(e) => {
                    let chain = vec![format!("slurm job {} ended {state}", t.id), e];
                    self.finish(stage, JobOutcome::Failed { key, chain }, t.submitted_at);
                    return;
                }
            }
        }
        let log = self.log_path(&t.id);
        let mut chain = vec![format!(
            "slurm job {} ended {state}{} without a result",
            t.id,
            exit.map(|e| format!(" (exit code {e})")).unwrap_or_default()
        )];
        chain.push(match tail(&log) {
            Some(text) if !text.trim().is_empty() => {
                format!("the end of its output `{}`:\n{text}", log.display())
            }
            _ => format!("its output `{}` is empty", log.display()),
        });
        let _ = std::fs::remove_file(self.files(&key).id);
        self.finish(t.stage, JobOutcome::Failed { key, chain }, t.submitted_at);
    }

    fn log_path(&self, id: &str) -> PathBuf {
        self.options.dir.join("logs").join(format!("{id}.out"))
    }

    /// Cancels every tracked job and fails its stage.
    fn cancel_all(&mut self) {
        let ids: Vec<String> = self.tracked.values().map(|t| t.id.clone()).collect();
        if !ids.is_empty() {
            let _ = Command::new("scancel").args(&ids).status();
        }
        for (key, t) in std::mem::take(&mut self.tracked) {
            let chain = vec![format!("interrupted: slurm job {} was cancelled", t.id)];
            let _ = std::fs::remove_file(self.files(&key).id);
            self.finish(t.stage, JobOutcome::Failed { key, chain }, t.submitted_at);
        }
        for (stage, job) in std::mem::take(&mut self.queued) {
            let chain = vec!["interrupted before it was submitted".to_string()];
            self.finish(stage, JobOutcome::Failed { key: job.key(), chain }, self.now());
        }
    }
}

impl Executor for Slurm<'_, '_> {
    fn submit(&mut self, stage: usize, job: Job) {
        match self.cached(&job) {
            Ok(Some(outputs)) => {
                let outcome = JobOutcome::Done { key: job.key(), status: Status::Cached, outputs };
                self.finish(stage, outcome, self.now());
            }
            Ok(None) => self.queued.push((stage, job)),
            Err(e) => self.finish(stage, JobOutcome::Fatal(e), self.now()),
        }
    }

    fn next(&mut self) -> Option<Message> {
        loop {
            if let Some(m) = self.reports.pop_front() {
                return Some(m);
            }
            if INTERRUPTED.load(Ordering::SeqCst) {
                self.cancel_all();
                if let Some(m) = self.reports.pop_front() {
                    return Some(m);
                }
            }
            self.flush();
            if !self.reports.is_empty() {
                continue;
            }
            if self.tracked.is_empty() {
                return None;
            }
            self.poll();
            if self.reports.is_empty() {
                std::thread::sleep(POLL);
            }
        }
    }
}

/// `sbatch`: returns the job id (of the array, for `array: Some(n)`).
fn sbatch(
    name: &str,
    r: &Resources,
    log: &Path,
    array: Option<usize>,
    wrap: &str,
) -> Result<String, String> {
    let mut cmd = Command::new("sbatch");
    cmd.arg("--parsable").arg("--no-requeue").arg(format!("--job-name={name}"));
    cmd.arg(format!("--output={}", log.display()));
    if let Some(n) = array {
        cmd.arg(format!("--array=0-{}", n - 1));
    }
    if let Some(c) = r.cpus {
        cmd.arg(format!("--cpus-per-task={c}"));
    }
    if let Some(m) = &r.mem {
        cmd.arg(format!("--mem={m}"));
    }
    if let Some(t) = &r.time {
        cmd.arg(format!("--time={t}"));
    }
    if let Some(g) = r.gpus.filter(|&g| g > 0) {
        cmd.arg(format!("--gres=gpu:{g}"));
    }
    if let Some(p) = &r.partition {
        cmd.arg(format!("--partition={p}"));
    }
    cmd.args(&r.sbatch);
    cmd.arg(format!("--wrap={wrap}"));
    let out =
        cmd.output().map_err(|e| format!("cannot run `sbatch`: {e} (is Slurm installed?)"))?;
    if !out.status.success() {
        return Err(format!("`sbatch` failed: {}", String::from_utf8_lossy(&out.stderr).trim()));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    // `--parsable` prints `id` or `id;cluster`.
    let id = text.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() {
        return Err("`sbatch` printed no job id".into());
    }
    Ok(id)
}

/// A job's final state and exit code from `scontrol show job`, or `UNKNOWN` once Slurm has
/// forgotten it.
fn job_state(id: &str) -> (String, Option<String>) {
    let Ok(out) = Command::new("scontrol").args(["show", "job", "-o", id]).output() else {
        return ("UNKNOWN".into(), None);
    };
    let text = String::from_utf8_lossy(&out.stdout);
    let field =
        |name: &str| text.split_whitespace().find_map(|w| w.strip_prefix(name).map(str::to_string));
    (field("JobState=").unwrap_or_else(|| "UNKNOWN".into()), field("ExitCode="))
}

fn read_result(path: &Path) -> Option<WorkerResult> {
    let bytes = std::fs::read(path).ok()?;
    serde_json::from_slice(&bytes).ok()
}

fn tail(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    let lines: Vec<&str> = text.lines().collect();
    Some(lines[lines.len().saturating_sub(TAIL)..].join("\n"))
}

/// `path` quoted for the shell that runs `--wrap`.
fn quote(path: &Path) -> String {
    format!("'{}'", path.display().to_string().replace('\'', r"'\''"))
}
