//! Execution: a scheduler that hands every ready stage's job to an executor (by default the
//! local one: stage threads, with rayon's global pool for the stages' inner parallelism) and
//! turns what comes back into events.
//!
//! The parts follow the work: [`schedule`] keeps the state of every stage, builds a stage's
//! job when its inputs exist (its key comes from the digests its producers actually wrote, so
//! an upstream re-run with identical bytes leaves it cached: early cutoff), reacts to each job's
//! end and writes `outputs:` ([`outputs`]); [`job`] is the per-key job itself, one function run
//! the same way by every executor and by `pipeline exec`; [`local`] has the [`Executor`] trait
//! and the local executor. A corrupt input object sends the producing stage back to be
//! recomputed. A failed stage stops only its dependents, which are `skipped`.

use std::collections::BTreeSet;
use std::sync::Arc;
use std::time::{Duration, Instant};

use cache::{CacheError, Store};

use crate::event::{Event, SummaryStage};
use crate::plan::Plan;

pub mod job;
pub mod local;
pub mod outputs;
pub mod schedule;

pub use job::{error_chain, execute, Job, JobEnv, JobInput, JobOutcome};
pub use local::{Executor, Local, Message, Report};
pub use outputs::{write_atomic, write_output};

/// How to run.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Worker threads; 0 means the number of cores.
    pub jobs: usize,
    /// Stages recomputed even when cached.
    pub force: BTreeSet<usize>,
    /// When set, only these stages and what they depend on.
    pub only: Option<BTreeSet<usize>>,
    /// How often long stages save the state they resume from after an interruption (kept in
    /// the cache until the stage finishes); `None`: they save nothing.
    pub save_every: Option<Duration>,
}

/// A run's result, as the summary event says it.
#[derive(Clone, Debug)]
pub struct RunReport {
    /// Every selected stage ran or was cached and every output was written.
    pub ok: bool,
    pub stages: Vec<SummaryStage>,
    /// Failed stages with their error chains.
    pub failures: Vec<(String, Vec<String>)>,
    /// `outputs:` that could not be written.
    pub output_errors: Vec<String>,
}

/// Errors that stop a run (the store itself failing); stage failures are in the report.
#[derive(Debug, thiserror::Error)]
pub enum ExecError {
    #[error(transparent)]
    Cache(#[from] CacheError),
    #[error("cannot start the stage threads")]
    Threads(#[source] std::io::Error),
}

/// Run `plan` against `store` on the local pool, reporting each event to `emit`. The last
/// event is the summary.
pub fn run(
    plan: &Plan<'_>,
    store: &Arc<dyn Store>,
    options: &RunOptions,
    emit: &mut dyn FnMut(&Event),
) -> Result<RunReport, ExecError> {
    let jobs = if options.jobs == 0 {
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    } else {
        options.jobs
    };
    init_pool(jobs);
    let start = Instant::now();
    let (tasks, queue) = std::sync::mpsc::channel();
    let queue = std::sync::Mutex::new(queue);
    std::thread::scope(|s| {
        for i in 0..jobs {
            let queue = &queue;
            std::thread::Builder::new()
                .name(format!("pipeline-stage-{i}"))
                .spawn_scoped(s, move || local::stage_thread(queue, plan, store, start))
                .map_err(ExecError::Threads)?;
        }
        let mut local = Local::new(tasks);
        schedule::drive(plan, store.as_ref(), &mut local, options, emit)
        // `local` drops here: the queue closes and the stage threads end.
    })
}

/// Sizes rayon's global pool, where stages run their inner parallelism, to `threads` (its
/// threads named `pipeline-N`). The pool is built once per process: after the first call (or
/// any earlier use of rayon) the size stays, which changes speed, never results.
pub fn init_pool(threads: usize) {
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("pipeline-{i}"))
        .build_global();
}
