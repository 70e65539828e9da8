//! The scheduler: the state of every stage, which jobs are ready, what each job's end means
//! for its dependents, and the `outputs:` copy at the end. It decides *when* a stage runs; the
//! [`Executor`] decides *where*.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use cache::{CacheError, Digest, Store};

use crate::event::{Event, Status, SummaryStage};
use crate::exec::job::{now_unix, Job, JobOutcome};
use crate::exec::local::{Executor, Message, Report};
use crate::exec::outputs::{gathered_output, write_output};
use crate::exec::{ExecError, RunOptions, RunReport};
use crate::failure::{self, Failure};
use crate::fresh::ref_name;
use crate::plan::Plan;

/// How many times one stage is recomputed because its stored output was corrupt.
const MAX_RECOMPUTE: usize = 3;

#[derive(Clone)]
enum Slot {
    Waiting,
    Running,
    Done { status: Status, key: Digest, outputs: BTreeMap<String, Digest>, seconds: f64 },
    Failed { key: Digest },
    Skipped,
}

/// Everything the scheduler keeps between messages.
struct State<'p, 'r> {
    plan: &'p Plan<'r>,
    selected: BTreeSet<usize>,
    slots: Vec<Slot>,
    forced: BTreeSet<usize>,
    recomputed: Vec<usize>,
    failures: Vec<(String, Vec<String>)>,
    consumers: Vec<BTreeSet<usize>>,
    ready: VecDeque<usize>,
    fatal: Option<CacheError>,
    /// The keys of the jobs submitted and not yet finished, and the ready stages held back
    /// because one of those has their key: two stages with one key (identical kind, parameters
    /// and input bytes) run once, and the second is then a cache hit. Submitting both could
    /// deadlock a local run: a worker that waits inside a stage (for its own parallel work) may
    /// pick up the other job and block on the lease its outer frame holds.
    running_keys: BTreeMap<usize, Digest>,
    /// Each held stage with the key it waits for: it goes back to `ready` when the job with
    /// that key ends, not before (a 1,000-instance sweep whose instances share 40 keys re-keyed
    /// every held instance at every job's end: quadratic).
    same_key: Vec<(usize, Digest)>,
}

/// Runs every selected stage of `plan` through `executor`, then writes `outputs:`.
pub fn drive(
    plan: &Plan<'_>,
    store: &dyn Store,
    executor: &mut dyn Executor,
    options: &RunOptions,
    emit: &mut dyn FnMut(&Event),
) -> Result<RunReport, ExecError> {
    let selected: BTreeSet<usize> = match &options.only {
        Some(only) => plan.with_ancestors(only),
        None => (0..plan.stages.len()).collect(),
    };
    let mut consumers: Vec<BTreeSet<usize>> = vec![BTreeSet::new(); plan.stages.len()];
    for (i, s) in plan.stages.iter().enumerate() {
        for src in s.inputs.values().flat_map(|input| input.sources()) {
            consumers[src.stage].insert(i);
        }
    }
    let ready = selected.iter().copied().filter(|&i| plan.dependencies(i).is_empty()).collect();
    let mut state = State {
        plan,
        selected,
        slots: vec![Slot::Waiting; plan.stages.len()],
        forced: options.force.clone(),
        recomputed: vec![0; plan.stages.len()],
        failures: Vec::new(),
        consumers,
        ready,
        fatal: None,
        running_keys: BTreeMap::new(),
        same_key: Vec::new(),
    };
    let mut output_errors;
    loop {
        loop {
            while state.fatal.is_none() {
                let Some(i) = state.ready.pop_front() else { break };
                let digests = input_digests(plan, &state.slots, i);
                let force = state.forced.contains(&i);
                match Job::for_stage(plan, i, &digests, force, options.save_every) {
                    Some(job) => {
                        let key = job.key();
                        if state.running_keys.values().any(|k| *k == key) {
                            state.same_key.push((i, key));
                            continue;
                        }
                        state.running_keys.insert(i, key);
                        state.slots[i] = Slot::Running;
                        executor.submit(i, job)
                    }
                    None => state.fail(
                        i,
                        Digest([0; 32]),
                        vec!["an input has no digest: this is a bug in pipeline".into()],
                        emit,
                    ),
                }
            }
            let Some(message) = executor.next() else { break };
            state.handle(store, message, emit)?;
        }
        if let Some(e) = state.fatal.take() {
            return Err(e.into());
        }
        let (again, errors) = state.write_outputs(store, emit)?;
        output_errors = errors;
        if !again {
            break;
        }
    }
    Ok(state.summary(output_errors, emit))
}

impl State<'_, '_> {
    fn name(&self, i: usize) -> String {
        self.plan.stages[i].name.clone()
    }

    fn kind(&self, i: usize) -> String {
        self.plan.stages[i].kind.kind().to_string()
    }

    /// What one message of the executor means.
    fn handle(
        &mut self,
        store: &dyn Store,
        message: Message,
        emit: &mut dyn FnMut(&Event),
    ) -> Result<(), ExecError> {
        let stage = message.stage;
        match message.report {
            Report::Started { key, at } => emit(&Event::Start {
                stage: self.name(stage),
                kind: self.kind(stage),
                key: key.to_string(),
                at,
            }),
            Report::Progress { done, total } => {
                emit(&Event::Progress { stage: self.name(stage), done, total })
            }
            Report::Text(text) => emit(&Event::Message { stage: self.name(stage), text }),
            Report::Finished { outcome, started, finished } => {
                if let Some(key) = self.running_keys.remove(&stage) {
                    let (free, held): (Vec<_>, Vec<_>) =
                        self.same_key.drain(..).partition(|(_, k)| *k == key);
                    self.same_key = held;
                    for (i, _) in free.into_iter().rev() {
                        self.ready.push_front(i);
                    }
                }
                self.finished(store, stage, outcome, started, finished, emit)?
            }
        }
        Ok(())
    }

    fn finished(
        &mut self,
        store: &dyn Store,
        stage: usize,
        outcome: JobOutcome,
        started: f64,
        finished: f64,
        emit: &mut dyn FnMut(&Event),
    ) -> Result<(), ExecError> {
        match outcome {
            JobOutcome::Done { key, status, outputs } => {
                if let Err(e) = store.put_ref(&ref_name(self.plan, stage), &key) {
                    self.slots[stage] = Slot::Waiting;
                    self.fatal.get_or_insert(e);
                    return Ok(());
                }
                emit(&Event::Finish {
                    stage: self.name(stage),
                    kind: self.kind(stage),
                    status,
                    key: key.to_string(),
                    seconds: finished - started,
                    started,
                    finished,
                    outputs: hex_map(&outputs),
                });
                self.slots[stage] =
                    Slot::Done { status, key, outputs, seconds: finished - started };
                self.forced.remove(&stage);
                for &c in &self.consumers[stage] {
                    let deps_done = self
                        .plan
                        .dependencies(c)
                        .iter()
                        .all(|d| matches!(self.slots[*d], Slot::Done { .. }));
                    if self.selected.contains(&c)
                        && matches!(self.slots[c], Slot::Waiting)
                        && deps_done
                        && !self.ready.contains(&c)
                        && !self.same_key.iter().any(|(held, _)| *held == c)
                    {
                        self.ready.push_back(c);
                    }
                }
            }
            JobOutcome::Failed { key, chain } | JobOutcome::Undecodable { key, chain, .. } => {
                emit(&Event::Failed {
                    stage: self.name(stage),
                    kind: self.kind(stage),
                    key: key.to_string(),
                    error: chain.join(": "),
                    chain: chain.clone(),
                    started,
                    finished,
                });
                let record = Failure {
                    key,
                    error: chain.clone(),
                    finished_unix: now_unix(),
                    seconds: finished - started,
                };
                if let Err(e) = failure::record(store, self.plan, stage, &record) {
                    self.fatal.get_or_insert(e);
                }
                self.failures.push((self.name(stage), chain));
                self.slots[stage] = Slot::Failed { key };
                self.skip_dependents(stage, emit);
            }
            JobOutcome::BadInput { input, digest, path } => {
                let producer = self
                    .plan
                    .input_slots(stage)
                    .into_iter()
                    .find(|s| s.key == input)
                    .map(|s| s.source.stage)
                    .unwrap_or(stage);
                emit(&Event::Corrupt {
                    stage: self.name(producer),
                    digest: digest.to_string(),
                    path,
                });
                self.slots[stage] = Slot::Waiting;
                if self.recomputed[producer] >= MAX_RECOMPUTE {
                    let chain = vec![format!(
                        "input object {digest} of stage `{}` stays corrupt after {MAX_RECOMPUTE} recomputations",
                        self.name(producer)
                    )];
                    self.fail(stage, Digest([0; 32]), chain, emit);
                } else if !matches!(self.slots[producer], Slot::Running) {
                    self.recomputed[producer] += 1;
                    self.forced.insert(producer);
                    self.slots[producer] = Slot::Waiting;
                    self.ready.push_back(producer);
                }
            }
            JobOutcome::Fatal(e) => {
                self.slots[stage] = Slot::Waiting;
                self.fatal.get_or_insert(e);
            }
        }
        Ok(())
    }

    /// Fails `stage` without it having run (an impossible state, or inputs that stay corrupt).
    fn fail(
        &mut self,
        stage: usize,
        key: Digest,
        chain: Vec<String>,
        emit: &mut dyn FnMut(&Event),
    ) {
        emit(&Event::Failed {
            stage: self.name(stage),
            kind: self.kind(stage),
            key: if key == Digest([0; 32]) { String::new() } else { key.to_string() },
            error: chain.join(": "),
            chain: chain.clone(),
            started: 0.0,
            finished: 0.0,
        });
        self.failures.push((self.name(stage), chain));
        self.slots[stage] = Slot::Failed { key };
        self.skip_dependents(stage, emit);
    }

    fn skip_dependents(&mut self, failed: usize, emit: &mut dyn FnMut(&Event)) {
        let because = self.name(failed);
        let mut todo: Vec<usize> = self.consumers[failed].iter().copied().collect();
        while let Some(c) = todo.pop() {
            if !self.selected.contains(&c) || !matches!(self.slots[c], Slot::Waiting) {
                continue;
            }
            self.slots[c] = Slot::Skipped;
            emit(&Event::Skipped {
                stage: self.name(c),
                kind: self.kind(c),
                because: format!("{because} failed"),
            });
            todo.extend(self.consumers[c].iter().copied());
        }
    }

    /// Writes `outputs:`; a corrupt object sends its stage back to be recomputed (then the
    /// first value is true and the caller runs the stages again).
    fn write_outputs(
        &mut self,
        store: &dyn Store,
        emit: &mut dyn FnMut(&Event),
    ) -> Result<(bool, Vec<String>), ExecError> {
        let plan = self.plan;
        let mut output_errors = Vec::new();
        'outputs: for out in &plan.outputs {
            let name = match out.gather {
                true => format!("{}[*]", plan.stages[out.from[0]].instance_of),
                false => plan.stages[out.from[0]].name.clone(),
            };
            let mut members = Vec::with_capacity(out.from.len());
            for &stage in &out.from {
                let Slot::Done { outputs, .. } = &self.slots[stage] else { continue 'outputs };
                let Some(digest) = outputs.get(&out.port).copied() else { continue 'outputs };
                match store.get_object(&digest) {
                    Ok(bytes) => members.push((stage, bytes)),
                    Err(CacheError::Corrupt { digest, path })
                        if self.recomputed[stage] < MAX_RECOMPUTE =>
                    {
                        emit(&Event::Corrupt {
                            stage: plan.stages[stage].name.clone(),
                            digest: digest.to_string(),
                            path: path.display().to_string(),
                        });
                        self.recomputed[stage] += 1;
                        self.forced.insert(stage);
                        self.slots[stage] = Slot::Waiting;
                        self.ready.push_back(stage);
                        return Ok((true, output_errors));
                    }
                    Err(e) => return Err(e.into()),
                }
            }
            let written = if out.gather {
                gathered_output(plan, &members, out)
                    .and_then(|bytes| write_output(&bytes, &out.ty, &out.path))
            } else {
                write_output(&members[0].1, &out.ty, &out.path)
            };
            let (port, path) = (out.port.clone(), out.path.display().to_string());
            match written {
                Ok(()) => emit(&Event::Output { stage: name, port, path }),
                Err(error) => {
                    output_errors.push(format!("output `{name}.{port}` → `{path}`: {error}"));
                    emit(&Event::OutputFailed { stage: name, port, path, error });
                }
            }
        }
        Ok((false, output_errors))
    }

    fn summary(self, output_errors: Vec<String>, emit: &mut dyn FnMut(&Event)) -> RunReport {
        let plan = self.plan;
        let stages: Vec<SummaryStage> = self
            .selected
            .iter()
            .map(|&i| {
                let s = &plan.stages[i];
                let (status, key, seconds, outputs) = match &self.slots[i] {
                    Slot::Done { status, key, outputs, seconds } => {
                        (*status, Some(key.to_string()), *seconds, hex_map(outputs))
                    }
                    Slot::Failed { key } => {
                        (Status::Failed, Some(key.to_string()), 0.0, BTreeMap::new())
                    }
                    Slot::Skipped | Slot::Waiting | Slot::Running => {
                        (Status::Skipped, None, 0.0, BTreeMap::new())
                    }
                };
                SummaryStage {
                    name: s.name.clone(),
                    kind: s.kind.kind().to_string(),
                    instance_of: (!s.axes.is_empty()).then(|| s.instance_of.clone()),
                    axes: s.axis_values.clone(),
                    status,
                    key,
                    seconds,
                    outputs,
                }
            })
            .collect();
        let ok = self.failures.is_empty()
            && output_errors.is_empty()
            && stages.iter().all(|s| matches!(s.status, Status::Ran | Status::Cached));
        emit(&Event::Summary { ok, stages: stages.clone() });
        RunReport { ok, stages, failures: self.failures, output_errors }
    }
}

fn hex_map(m: &BTreeMap<String, Digest>) -> BTreeMap<String, String> {
    m.iter().map(|(k, v)| (k.clone(), v.to_string())).collect()
}

/// Input name (as in the key document) → digest, from the producers' finished slots.
fn input_digests(plan: &Plan<'_>, slots: &[Slot], stage: usize) -> BTreeMap<String, Digest> {
    plan.input_slots(stage)
        .into_iter()
        .filter_map(|slot| match &slots[slot.source.stage] {
            Slot::Done { outputs, .. } => outputs.get(&slot.source.port).map(|d| (slot.key, *d)),
            _ => None,
        })
        .collect()
}
