//! Executors: where jobs run. The scheduler hands each ready job to an [`Executor`] and reads
//! back what happens to it as [`Message`]s, in one place (cargo's job queue is the model); the
//! local executor runs jobs on a rayon pool, whose threads the stages also use for their inner
//! parallelism.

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

/// The local executor: every submitted job runs at once on the rayon pool of `scope`.
pub struct Local<'s, 'a, 'r> {
    scope: &'s rayon::Scope<'a>,
    plan: &'a Plan<'r>,
    store: &'a Arc<dyn Store>,
    start: Instant,
    tx: Sender<Message>,
    rx: Receiver<Message>,
    in_flight: usize,
}

impl<'s, 'a, 'r> Local<'s, 'a, 'r> {
    pub fn new(
        scope: &'s rayon::Scope<'a>,
        plan: &'a Plan<'r>,
        store: &'a Arc<dyn Store>,
        start: Instant,
    ) -> Self {
        let (tx, rx) = channel();
        Self { scope, plan, store, start, tx, rx, in_flight: 0 }
    }
}

impl Executor for Local<'_, '_, '_> {
    fn submit(&mut self, stage: usize, job: Job) {
        let (kind, store, start, tx) =
            (self.plan.stages[stage].kind, self.store, self.start, self.tx.clone());
        self.in_flight += 1;
        let key = job.key();
        self.scope.spawn(move |_| {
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
        });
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
