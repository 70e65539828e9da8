//! Execution: a coordinator that runs every ready stage concurrently on a rayon pool.
//!
//! The coordinator (the calling thread) keeps the state of every stage and hands ready stages
//! to the pool (`--jobs` threads; stages use the same pool for their inner parallelism). A
//! stage's key is computed when it becomes ready, from the digests its producers actually
//! wrote, so an upstream re-run with identical bytes leaves it cached (early cutoff).
//!
//! Per key, a worker: looks for a complete entry (cached); else takes the cache's key lock,
//! looks again (another process may just have finished it), loads and decodes its inputs,
//! runs the stage, stores the output objects and writes the entry last, then points the
//! stage's ref at the key. A corrupt input object (the cache removes it on read) sends the
//! producing stage back to be recomputed. A failed stage stops only its dependents, which are
//! `skipped`. After the stages, `outputs:` are copied out of the cache, atomically.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::io::Write;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::sync::mpsc::{channel, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use arrow::record_batch::RecordBatch;
use cache::{Cache, CacheError, Digest, Entry, ObjectWriter};

use crate::artifact;
use crate::event::{Event, Status, SummaryStage};
use crate::failure::{self, Failure};
use crate::fresh::{key_document, ref_name};
use crate::plan::Plan;
use crate::stage::{Artifact, Context, Form, OutputFile, OutputSink, ProgressSink, ResumeStore};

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

/// Errors that stop a run (the cache itself failing); stage failures are in the report.
#[derive(Debug, thiserror::Error)]
pub enum ExecError {
    #[error(transparent)]
    Cache(#[from] CacheError),
    #[error("cannot start the worker threads")]
    Pool(#[from] rayon::ThreadPoolBuildError),
}

/// How many times one stage is recomputed because its stored output was corrupt.
const MAX_RECOMPUTE: usize = 3;

enum Outcome {
    Done {
        key: Digest,
        status: Status,
        outputs: BTreeMap<String, Digest>,
        started: f64,
        finished: f64,
    },
    Failed {
        key: Digest,
        chain: Vec<String>,
        started: f64,
        finished: f64,
    },
    /// An input object was corrupt or missing: recompute `producer`.
    BadInput {
        producer: usize,
        digest: Digest,
        path: String,
    },
    Fatal(CacheError),
}

enum Msg {
    Started { stage: usize, key: Digest, at: f64 },
    Progress { stage: usize, done: u64, total: Option<u64> },
    Text { stage: usize, text: String },
    Finished { stage: usize, outcome: Outcome },
}

#[derive(Clone)]
enum Slot {
    Waiting,
    Running,
    Done { status: Status, key: Digest, outputs: BTreeMap<String, Digest>, seconds: f64 },
    Failed { key: Digest },
    Skipped,
}

/// Run `plan` against `cache`, reporting each event to `emit`. The last event is the summary.
pub fn run(
    plan: &Plan<'_>,
    cache: &Cache,
    options: &RunOptions,
    emit: &mut dyn FnMut(&Event),
) -> Result<RunReport, ExecError> {
    let jobs = if options.jobs == 0 {
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    } else {
        options.jobs
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .thread_name(|i| format!("pipeline-{i}"))
        .build()?;
    let selected: BTreeSet<usize> = match &options.only {
        Some(only) => plan.with_ancestors(only),
        None => (0..plan.stages.len()).collect(),
    };
    let start = Instant::now();
    let mut slots = vec![Slot::Waiting; plan.stages.len()];
    let mut forced = options.force.clone();
    let mut recomputed = vec![0usize; plan.stages.len()];
    let mut failures = Vec::new();
    let mut output_errors = Vec::new();
    let mut fatal: Option<CacheError> = None;
    let mut consumers: Vec<BTreeSet<usize>> = vec![BTreeSet::new(); plan.stages.len()];
    for (i, s) in plan.stages.iter().enumerate() {
        for src in s.inputs.values().flat_map(|input| input.sources()) {
            consumers[src.stage].insert(i);
        }
    }

    let mut ready: VecDeque<usize> =
        selected.iter().copied().filter(|&i| plan.dependencies(i).is_empty()).collect();
    loop {
        pool.in_place_scope(|scope| {
            let (tx, rx) = channel::<Msg>();
            let mut in_flight = 0usize;
            // The keys of the stages running now, and the ready stages held back because a
            // running one has their key: two stages with one key (identical kind, parameters
            // and input bytes) run once, and the second is then a cache hit. Locking the key
            // twice in one process could deadlock: a worker that waits inside a stage (for its
            // own parallel work) may pick up the other stage and block on a lock it holds.
            let mut running_keys: BTreeMap<usize, Digest> = BTreeMap::new();
            let mut same_key: Vec<usize> = Vec::new();
            loop {
                while fatal.is_none() {
                    let Some(i) = ready.pop_front() else { break };
                    let inputs = input_digests(plan, &slots, i);
                    let key = key_document(&plan.stages[i], inputs.iter().map(|(k, v)| (k.clone(), v.to_string())).collect()).key();
                    if running_keys.values().any(|k| *k == key) {
                        same_key.push(i);
                        continue;
                    }
                    running_keys.insert(i, key);
                    slots[i] = Slot::Running;
                    let tx = tx.clone();
                    let force = forced.contains(&i);
                    scope.spawn(move |_| {
                        let outcome = run_one(plan, cache, i, inputs, force, options.save_every, start, &tx);
                        let _ = tx.send(Msg::Finished { stage: i, outcome });
                    });
                    in_flight += 1;
                }
                if in_flight == 0 {
                    break;
                }
                let Ok(msg) = rx.recv() else { break };
                let name = |i: usize| plan.stages[i].name.clone();
                let kind = |i: usize| plan.stages[i].kind.kind().to_string();
                match msg {
                    Msg::Started { stage, key, at } => {
                        emit(&Event::Start { stage: name(stage), kind: kind(stage), key: key.to_string(), at })
                    }
                    Msg::Progress { stage, done, total } => emit(&Event::Progress { stage: name(stage), done, total }),
                    Msg::Text { stage, text } => emit(&Event::Message { stage: name(stage), text }),
                    Msg::Finished { stage, outcome } => {
                        in_flight -= 1;
                        running_keys.remove(&stage);
                        for held in same_key.drain(..).rev() {
                            ready.push_front(held);
                        }
                        match outcome {
                            Outcome::Done { key, status, outputs, started, finished } => {
                                emit(&Event::Finish {
                                    stage: name(stage),
                                    kind: kind(stage),
                                    status,
                                    key: key.to_string(),
                                    seconds: finished - started,
                                    started,
                                    finished,
                                    outputs: hex_map(&outputs),
                                });
                                slots[stage] = Slot::Done { status, key, outputs, seconds: finished - started };
                                forced.remove(&stage);
                                for &c in &consumers[stage] {
                                    let deps_done = plan.dependencies(c).iter().all(|d| matches!(slots[*d], Slot::Done { .. }));
                                    if selected.contains(&c) && matches!(slots[c], Slot::Waiting) && deps_done && !ready.contains(&c) && !same_key.contains(&c) {
                                        ready.push_back(c);
                                    }
                                }
                            }
                            Outcome::Failed { key, chain, started, finished } => {
                                emit(&Event::Failed {
                                    stage: name(stage),
                                    kind: kind(stage),
                                    key: key.to_string(),
                                    error: chain.join(": "),
                                    chain: chain.clone(),
                                    started,
                                    finished,
                                });
                                let record = Failure { key, error: chain.clone(), finished_unix: now_unix(), seconds: finished - started };
                                if let Err(e) = failure::record(cache, plan, stage, &record) {
                                    fatal.get_or_insert(e);
                                }
                                failures.push((name(stage), chain));
                                slots[stage] = Slot::Failed { key };
                                skip_dependents(plan, stage, &consumers, &selected, &mut slots, emit);
                            }
                            Outcome::BadInput { producer, digest, path } => {
                                emit(&Event::Corrupt { stage: name(producer), digest: digest.to_string(), path });
                                slots[stage] = Slot::Waiting;
                                if recomputed[producer] >= MAX_RECOMPUTE {
                                    let chain = vec![format!("input object {digest} of stage `{}` stays corrupt after {MAX_RECOMPUTE} recomputations", name(producer))];
                                    emit(&Event::Failed { stage: name(stage), kind: kind(stage), key: String::new(), error: chain.join(": "), chain: chain.clone(), started: 0.0, finished: 0.0 });
                                    failures.push((name(stage), chain));
                                    slots[stage] = Slot::Failed { key: Digest([0; 32]) };
                                    skip_dependents(plan, stage, &consumers, &selected, &mut slots, emit);
                                } else if !matches!(slots[producer], Slot::Running) {
                                    recomputed[producer] += 1;
                                    forced.insert(producer);
                                    slots[producer] = Slot::Waiting;
                                    ready.push_back(producer);
                                }
                            }
                            Outcome::Fatal(e) => {
                                slots[stage] = Slot::Waiting;
                                fatal.get_or_insert(e);
                            }
                        }
                    }
                }
            }
        });
        if let Some(e) = fatal.take() {
            return Err(e.into());
        }
        // Write `outputs:`; a corrupt object sends its stage back to be recomputed.
        let mut again = false;
        output_errors.clear();
        'outputs: for out in &plan.outputs {
            let name = match out.gather {
                true => format!("{}[*]", plan.stages[out.from[0]].instance_of),
                false => plan.stages[out.from[0]].name.clone(),
            };
            let mut members = Vec::with_capacity(out.from.len());
            for &stage in &out.from {
                let Slot::Done { outputs, .. } = &slots[stage] else { continue 'outputs };
                let Some(digest) = outputs.get(&out.port).copied() else { continue 'outputs };
                match cache.get_object(&digest) {
                    Ok(bytes) => members.push((stage, bytes)),
                    Err(CacheError::Corrupt { digest, path })
                        if recomputed[stage] < MAX_RECOMPUTE =>
                    {
                        emit(&Event::Corrupt {
                            stage: plan.stages[stage].name.clone(),
                            digest: digest.to_string(),
                            path: path.display().to_string(),
                        });
                        recomputed[stage] += 1;
                        forced.insert(stage);
                        slots[stage] = Slot::Waiting;
                        ready.push_back(stage);
                        again = true;
                        break 'outputs;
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
            match written {
                Ok(()) => emit(&Event::Output {
                    stage: name,
                    port: out.port.clone(),
                    path: out.path.display().to_string(),
                }),
                Err(error) => {
                    output_errors.push(format!(
                        "output `{name}.{}` → `{}`: {error}",
                        out.port,
                        out.path.display()
                    ));
                    emit(&Event::OutputFailed {
                        stage: name,
                        port: out.port.clone(),
                        path: out.path.display().to_string(),
                        error,
                    });
                }
            }
        }
        if !again {
            break;
        }
    }

    let stages: Vec<SummaryStage> = selected
        .iter()
        .map(|&i| {
            let s = &plan.stages[i];
            let (status, key, seconds, outputs) = match &slots[i] {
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
    let ok = failures.is_empty()
        && output_errors.is_empty()
        && stages.iter().all(|s| matches!(s.status, Status::Ran | Status::Cached));
    emit(&Event::Summary { ok, stages: stages.clone() });
    Ok(RunReport { ok, stages, failures, output_errors })
}

fn hex_map(m: &BTreeMap<String, Digest>) -> BTreeMap<String, String> {
    m.iter().map(|(k, v)| (k.clone(), v.to_string())).collect()
}

fn skip_dependents(
    plan: &Plan<'_>,
    failed: usize,
    consumers: &[BTreeSet<usize>],
    selected: &BTreeSet<usize>,
    slots: &mut [Slot],
    emit: &mut dyn FnMut(&Event),
) {
    let because = plan.stages[failed].name.clone();
    let mut todo: Vec<usize> = consumers[failed].iter().copied().collect();
    while let Some(c) = todo.pop() {
        if !selected.contains(&c) || !matches!(slots[c], Slot::Waiting) {
            continue;
        }
        slots[c] = Slot::Skipped;
        emit(&Event::Skipped {
            stage: plan.stages[c].name.clone(),
            kind: plan.stages[c].kind.kind().to_string(),
            because: format!("{because} failed"),
        });
        todo.extend(consumers[c].iter().copied());
    }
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

fn now_unix() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0)
}

/// The whole error chain of `e`, outermost first.
pub fn error_chain(e: &(dyn std::error::Error + 'static)) -> Vec<String> {
    let mut chain = vec![e.to_string()];
    let mut source = e.source();
    while let Some(s) = source {
        let text = s.to_string();
        if chain.last() != Some(&text) {
            chain.push(text);
        }
        source = s.source();
    }
    chain
}

#[allow(clippy::too_many_arguments)]
fn run_one(
    plan: &Plan<'_>,
    cache: &Cache,
    i: usize,
    inputs: BTreeMap<String, Digest>,
    force: bool,
    save_every: Option<Duration>,
    start: Instant,
    tx: &Sender<Msg>,
) -> Outcome {
    let stage = &plan.stages[i];
    let doc = key_document(stage, inputs.iter().map(|(k, v)| (k.clone(), v.to_string())).collect());
    let key = doc.key();
    let t0 = start.elapsed().as_secs_f64();
    let cached = |started: f64| -> Result<Option<Outcome>, CacheError> {
        if force {
            return Ok(None);
        }
        match cache.get_entry(&key)? {
            Some(entry) if cache.has_outputs(&entry) => {
                cache.put_ref(&ref_name(plan, i), &key)?;
                let finished = start.elapsed().as_secs_f64();
                Ok(Some(Outcome::Done {
                    key,
                    status: Status::Cached,
                    outputs: entry.outputs,
                    started,
                    finished,
                }))
            }
            _ => Ok(None),
        }
    };
    let attempt = || -> Result<Outcome, CacheError> {
        if let Some(done) = cached(t0)? {
            return Ok(done);
        }
        let _lock = cache.lock_key(&key)?;
        if let Some(done) = cached(t0)? {
            return Ok(done);
        }
        let started = start.elapsed().as_secs_f64();
        let _ = tx.send(Msg::Started { stage: i, key, at: started });
        let failed = |chain: Vec<String>| Outcome::Failed {
            key,
            chain,
            started,
            finished: start.elapsed().as_secs_f64(),
        };

        let mut artifacts = BTreeMap::new();
        let mut stored = Vec::new();
        let mut gathered: BTreeMap<&str, Vec<(&artifact::Tags, RecordBatch)>> = BTreeMap::new();
        for slot in plan.input_slots(i) {
            let (port, src) = (slot.port, slot.source);
            let Some(digest) = inputs.get(&slot.key).copied() else {
                return Ok(failed(vec![format!(
                    "input `{port}` has no digest: this is a bug in pipeline"
                )]));
            };
            let Some(ty) = plan.output_type(src.stage, &src.port) else {
                return Ok(failed(vec![format!(
                    "input `{port}` has no type: this is a bug in pipeline"
                )]));
            };
            let bad_input = |e: CacheError| match e {
                CacheError::Corrupt { digest, path }
                | CacheError::MissingObject { digest, path } => Ok(Outcome::BadInput {
                    producer: src.stage,
                    digest,
                    path: path.display().to_string(),
                }),
                e => Err(e),
            };
            let undecodable = |e: artifact::ArtifactError| {
                let mut chain = vec![format!("input `{port}` (object {digest})")];
                chain.extend(error_chain(&e));
                failed(chain)
            };
            // Inputs the kind reads in parts stay in their file (checked against the digest),
            // decoded row group by row group; the others (and gathered members) are decoded
            // whole here.
            let streamed = stage.kind.streamed_inputs().contains(&port);
            if ty.form == Form::Table && streamed && slot.tags.is_none() {
                let file = match cache.open_object(&digest) {
                    Ok(f) => f,
                    Err(e) => return bad_input(e),
                };
                match artifact::TableFile::open(file).and_then(|t| t.check_type(&ty).map(|()| t)) {
                    Ok(t) => stored.push((port.to_string(), t)),
                    Err(e) => return Ok(undecodable(e)),
                }
                continue;
            }
            let bytes = match cache.get_object(&digest) {
                Ok(b) => b,
                Err(e) => return bad_input(e),
            };
            match (artifact::decode(bytes, &ty), slot.tags) {
                (Ok(Artifact::Table(t)), Some(tags)) => {
                    gathered.entry(port).or_default().push((tags, t));
                }
                (Ok(a), _) => {
                    artifacts.insert(port.to_string(), Arc::new(a));
                }
                (Err(e), _) => return Ok(undecodable(e)),
            }
        }
        for (port, members) in gathered {
            let members: Vec<_> = members.iter().map(|(t, b)| (*t, b)).collect();
            match artifact::gather_tables(&members) {
                Ok(t) => {
                    artifacts.insert(port.to_string(), Arc::new(Artifact::Table(t)));
                }
                Err(e) => {
                    let mut chain = vec![format!("gathered input `{port}`")];
                    chain.extend(error_chain(&e));
                    return Ok(failed(chain));
                }
            }
        }
        let scratch = match tempfile::Builder::new().prefix("pipeline-scratch-").tempdir() {
            Ok(d) => d,
            Err(e) => {
                return Ok(failed(vec![
                    "cannot create a scratch directory".to_string(),
                    e.to_string(),
                ]))
            }
        };
        if force {
            // Asked to recompute: start over rather than from an interrupted run's state.
            cache.remove_partial(&key)?;
        }
        let progress = Arc::new(Progress::new(i, tx.clone()));
        let sink = Arc::new(CacheSink { cache: cache.clone(), done: Arc::default() });
        let mut ctx = Context::new(artifacts, stage.seed, progress, scratch.path().to_path_buf())
            .with_output_sink(Arc::clone(&sink) as Arc<dyn OutputSink>);
        for (port, table) in stored {
            ctx = ctx.with_stored_table(port, table);
        }
        if let Some(every) = save_every {
            ctx = ctx.with_resume(Arc::new(CacheResume { cache: cache.clone(), key }), every);
        }
        let result = catch_unwind(AssertUnwindSafe(|| stage.kind.run(&stage.params, &ctx)));
        let outputs = match result {
            Ok(Ok(outputs)) => outputs,
            Ok(Err(e)) => return Ok(failed(error_chain(&e))),
            Err(panic) => {
                let text = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "unknown panic".to_string());
                return Ok(failed(vec![format!(
                    "the stage panicked: {text} (this is a bug in pipeline)"
                )]));
            }
        };
        // Each output goes to the cache as it is encoded (tables row group by row group), or
        // was written there by the stage already (`Context::table_writer`).
        let mut digests = BTreeMap::new();
        let written = ctx.written_outputs();
        for port in stage.kind.outputs() {
            let digest = match (outputs.get(port.name), sink.take(port.name)) {
                (Some(Artifact::File(bytes)), None) if matches!(port.ty.form, Form::File { .. }) => {
                    cache.put_object(bytes)?
                }
                (Some(a), None) => {
                    let writer = cache.object_writer()?;
                    match artifact::encode_into(a, &port.ty, writer) {
                        Ok(w) => w.commit()?,
                        Err(e) => {
                            let mut chain = vec![format!("output `{}`", port.name)];
                            chain.extend(error_chain(&e));
                            return Ok(failed(chain));
                        }
                    }
                }
                (None, Some(writer)) => writer.commit()?,
                (Some(_), Some(_)) => {
                    return Ok(failed(vec![format!(
                        "the stage both returned and wrote output `{}` (this is a bug in the stage kind)",
                        port.name
                    )]))
                }
                (None, None) => {
                    return Ok(failed(vec![format!(
                        "the stage returned no output `{}` (this is a bug in the stage kind)",
                        port.name
                    )]))
                }
            };
            digests.insert(port.name.to_string(), digest);
        }
        if let Some(extra) = outputs
            .keys()
            .chain(written.iter())
            .find(|k| !stage.kind.outputs().iter().any(|p| p.name == k.as_str()))
        {
            return Ok(failed(vec![format!("the stage returned an undeclared output `{extra}` (this is a bug in the stage kind)")]));
        }
        let finished = start.elapsed().as_secs_f64();
        let entry = Entry {
            key_document: doc.to_value(),
            outputs: digests.clone(),
            seconds: finished - started,
            finished_unix: now_unix(),
            versions: BTreeMap::from([
                ("pipeline".to_string(), env!("CARGO_PKG_VERSION").to_string()),
                (format!("kind:{}", stage.kind.kind()), stage.kind.version().to_string()),
            ]),
        };
        cache.put_entry(&key, &entry)?;
        cache.remove_partial(&key)?;
        cache.put_ref(&ref_name(plan, i), &key)?;
        Ok(Outcome::Done { key, status: Status::Ran, outputs: digests, started, finished })
    };
    attempt().unwrap_or_else(Outcome::Fatal)
}

/// Where a stage's streamed outputs go: objects being written to the cache's `tmp/`, hashed
/// as they are written, committed under their digest once the stage has succeeded (dropped,
/// and so removed, when it fails).
struct CacheSink {
    cache: Cache,
    done: Arc<Mutex<BTreeMap<String, ObjectWriter>>>,
}

impl CacheSink {
    fn take(&self, port: &str) -> Option<ObjectWriter> {
        self.done.lock().ok()?.remove(port)
    }
}

impl OutputSink for CacheSink {
    fn create(&self, port: &str) -> std::io::Result<Box<dyn OutputFile>> {
        let writer = self.cache.object_writer().map_err(std::io::Error::other)?;
        Ok(Box::new(CacheFile { port: port.to_string(), writer, done: Arc::clone(&self.done) }))
    }
}

struct CacheFile {
    port: String,
    writer: ObjectWriter,
    done: Arc<Mutex<BTreeMap<String, ObjectWriter>>>,
}

impl Write for CacheFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.writer.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.writer.flush()
    }
}

impl OutputFile for CacheFile {
    fn finish(self: Box<Self>) -> std::io::Result<()> {
        let mut done = self.done.lock().map_err(|_| std::io::Error::other("poisoned"))?;
        done.insert(self.port, self.writer);
        Ok(())
    }
}

/// A stage's resumable state, kept in the cache under its key (see [`Cache::put_partial`]).
struct CacheResume {
    cache: Cache,
    key: Digest,
}

impl ResumeStore for CacheResume {
    fn load(&self) -> Option<Vec<u8>> {
        // An unreadable state only costs the time it would have saved.
        self.cache.get_partial(&self.key).ok().flatten()
    }

    fn save(&self, state: &[u8]) -> Result<(), String> {
        self.cache.put_partial(&self.key, state).map_err(|e| e.to_string())
    }
}

/// The Parquet bytes of a gathered `outputs:` entry: every member's table with its axis columns.
fn gathered_output(
    plan: &Plan<'_>,
    members: &[(usize, Vec<u8>)],
    out: &crate::plan::PlannedOutput,
) -> Result<Vec<u8>, String> {
    let mut tables = Vec::with_capacity(members.len());
    for (stage, bytes) in members {
        let (batch, _) =
            artifact::parquet_to_table(bytes.clone()).map_err(|e| error_chain(&e).join(": "))?;
        tables.push((&plan.stages[*stage].axis_values, batch));
    }
    let refs: Vec<_> = tables.iter().map(|(t, b)| (*t, b)).collect();
    let table = artifact::gather_tables(&refs).map_err(|e| error_chain(&e).join(": "))?;
    artifact::table_to_parquet(&table, &out.ty).map_err(|e| error_chain(&e).join(": "))
}

/// Write `bytes` (an artifact of type `ty`) to `path` atomically: CSV when a table goes to a
/// `.csv` path, the stored bytes otherwise.
pub fn write_output(bytes: &[u8], ty: &crate::ArtifactType, path: &Path) -> Result<(), String> {
    let csv = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    let data = if csv && ty.form == crate::Form::Table {
        let (batch, _) =
            artifact::parquet_to_table(bytes.to_vec()).map_err(|e| error_chain(&e).join(": "))?;
        artifact::table_to_csv(&batch).map_err(|e| error_chain(&e).join(": "))?
    } else {
        bytes.to_vec()
    };
    write_atomic(path, &data).map_err(|e| e.to_string())
}

/// Write to a temporary file beside `path`, flush, rename. The file gets the permissions any
/// new file gets (0666 less the umask), not the owner-only ones of a temporary file: results
/// are meant to be read by others.
pub fn write_atomic(path: &Path, data: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir)?;
    let mut builder = tempfile::Builder::new();
    builder.prefix(".pipeline-");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let mut tmp = builder.tempfile_in(&dir)?;
    tmp.write_all(data)?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}

/// Forwards a stage's progress to the coordinator, at most every 50 ms per stage.
struct Progress {
    stage: usize,
    tx: Mutex<Sender<Msg>>,
    state: Mutex<(u64, Option<u64>, Option<Instant>)>,
}

impl Progress {
    fn new(stage: usize, tx: Sender<Msg>) -> Self {
        Self { stage, tx: Mutex::new(tx), state: Mutex::new((0, None, None)) }
    }

    fn send(&self, msg: Msg) {
        if let Ok(tx) = self.tx.lock() {
            let _ = tx.send(msg);
        }
    }

    fn report(&self, force: bool) {
        let Ok(mut s) = self.state.lock() else { return };
        let due = force || s.2.is_none_or(|t| t.elapsed().as_millis() >= 50) || Some(s.0) == s.1;
        if due {
            s.2 = Some(Instant::now());
            let (done, total) = (s.0, s.1);
            drop(s);
            self.send(Msg::Progress { stage: self.stage, done, total });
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
        self.send(Msg::Text { stage: self.stage, text: text.to_string() });
    }
}
