//! Executors: where jobs run. The scheduler hands each ready job to an [`Executor`] and reads
//! back what happens to it as [`Message`]s, in one place (cargo's job queue is the model).
//!
//! The local executor runs jobs on its own threads, `jobs` of them, and the stages' inner
//! parallelism runs on rayon's global pool. A stage never runs on a pool thread: a pool thread
//! that waits for its own parallel work takes other queued work meanwhile, and if that were a
//! whole stage (a training of minutes), the waiting stage would wait for it too. Stage
//! threads only block while the pool works for them.

use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use cache::{Digest, Store};

use crate::exec::job::{execute, Job, JobEnv, JobOutcome};
use crate::plan::Plan;
use crate::stage::ProgressSink;

/// What an executor reports about one job. Times are seconds since the run began.
#[derive(Debug)]
pub enum Report {
    /// The job holds its key and started computing.
    Started { key: Digest, at: f64 },
    /// Progress in the stage's own units.
    Progress { done: u64, total: Option<u64> },
    /// A status text from the stage.
    Text(String),
    /// The job ended; `started` is when it was started or looked up.
    Finished { outcome: JobOutcome, started: f64, finished: f64 },
}

/// A report about the job of stage `stage`.
#[derive(Debug)]
pub struct Message {
    pub stage: usize,
    pub report: Report,
}

/// Runs jobs somewhere and says what happens to them.
pub trait Executor {
    /// Starts `job`, the run of stage `stage`; its reports come back through [`next`](Self::next).
    fn submit(&mut self, stage: usize, job: Job);
    /// Waits for the next report of a submitted job; `None` when no job is in flight.
    fn next(&mut self) -> Option<Message>;
}

/// A submitted job on its way to a stage thread.
pub struct Task {
    stage: usize,
    job: Job,
    reports: Sender<Message>,
}

/// The local executor: submitted jobs queue for the threads running [`stage_thread`].
pub struct Local {
    tasks: Sender<Task>,
    tx: Sender<Message>,
    rx: Receiver<Message>,
    in_flight: usize,
}

impl Local {
    /// An executor feeding `tasks`, the queue the stage threads take jobs from.
    pub fn new(tasks: Sender<Task>) -> Self {
        let (tx, rx) = channel();
        Self { tasks, tx, rx, in_flight: 0 }
    }
}

/// The body of a stage thread: takes jobs from `tasks` and runs them until the queue closes.
pub fn stage_thread(
    tasks: &Mutex<Receiver<Task>>,
    plan: &Plan<'_>,
    store: &Arc<dyn Store>,
    start: Instant,
) {
    loop {
        let next = match tasks.lock() {
            Ok(rx) => rx.recv(),
            Err(_) => return,
        };
        let Ok(task) = next else { return };
        run_task(task, plan, store, start);
    }
}

fn run_task(task: Task, plan: &Plan<'_>, store: &Arc<dyn Store>, start: Instant) {
    let Task { stage, job, reports: tx } = task;
    let kind = plan.stages[stage].kind;
    let key = job.key();
    let looked_up = start.elapsed().as_secs_f64();
    let began = Mutex::new(None);
    let on_start = || {
        let at = start.elapsed().as_secs_f64();
        if let Ok(mut b) = began.lock() {
            *b = Some(at);
        }
        let _ = tx.send(Message { stage, report: Report::Started { key, at } });
    };
    let progress = Arc::new(Progress::new(stage, tx.clone()));
    let env = JobEnv { progress, on_start: &on_start };
    let outcome = execute(&job, kind, store, &env);
    let started = began.lock().ok().and_then(|b| *b).unwrap_or(looked_up);
    let finished = start.elapsed().as_secs_f64();
    let report = Report::Finished { outcome, started, finished };
    let _ = tx.send(Message { stage, report });
}

impl Executor for Local {
    fn submit(&mut self, stage: usize, job: Job) {
        self.in_flight += 1;
        let task = Task { stage, job, reports: self.tx.clone() };
        if let Err(std::sync::mpsc::SendError(task)) = self.tasks.send(task) {
            // No stage thread is left (they only stop when the queue closes): report the job
            // as failed rather than wait for it forever.
            let chain = vec!["the stage threads stopped: this is a bug in pipeline".to_string()];
            let outcome = JobOutcome::Failed { key: task.job.key(), chain };
            let report = Report::Finished { outcome, started: 0.0, finished: 0.0 };
            let _ = self.tx.send(Message { stage: task.stage, report });
        }
    }

    fn next(&mut self) -> Option<Message> {
        if self.in_flight == 0 {
            return None;
        }
        let message = self.rx.recv().ok()?;
        if matches!(message.report, Report::Finished { .. }) {
            self.in_flight -= 1;
        }
        Some(message)
    }
}

/// Forwards a stage's progress to the scheduler, at most every 50 ms per stage.
struct Progress {
    stage: usize,
    tx: Mutex<Sender<Message>>,
    state: Mutex<(u64, Option<u64>, Option<Instant>)>,
}

impl Progress {
    fn new(stage: usize, tx: Sender<Message>) -> Self {
        Self { stage, tx: Mutex::new(tx), state: Mutex::new((0, None, None)) }
    }

    fn send(&self, report: Report) {
        if let Ok(tx) = self.tx.lock() {
            let _ = tx.send(Message { stage: self.stage, report });
        }
    }

    fn report(&self, force: bool) {
        let Ok(mut s) = self.state.lock() else { return };
        let due = force || s.2.is_none_or(|t| t.elapsed().as_millis() >= 50) || Some(s.0) == s.1;
        if due {
            s.2 = Some(Instant::now());
            let (done, total) = (s.0, s.1);
            drop(s);
            self.send(Report::Progress { done, total });
        }
    }
}

impl ProgressSink for Progress {
    fn set_total(&self, total: u64) {
        if let Ok(mut s) = self.state.lock() {
            s.1 = Some(total);
        }
        self.report(true);
    }
    fn advance(&self, delta: u64) {
        if let Ok(mut s) = self.state.lock() {
            s.0 += delta;
        }
        self.report(false);
    }
    fn message(&self, text: &str) {
        self.send(Report::Text(text.to_string()));
    }
}
