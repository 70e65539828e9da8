//! The stage job: a serializable description of one stage run, and [`execute`], the one
//! function that runs it against a store, whoever calls it (the local pool, `pipeline exec`, a
//! cluster worker).
//!
//! A job holds the key document (kind, kind version, resolved parameters, input digests, seed,
//! external fingerprint) and where each input comes from; its key is the document's hash. To
//! execute it: an entry under the key with every output stored means it is cached; else take
//! the key's lease, look again (another process may just have finished it), load and decode the
//! inputs, run the kind (a panic is a failure, not a crash), check that it returned exactly its
//! declared outputs, store the output objects, and write the entry last.

use std::collections::BTreeMap;
use std::io::Write;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use arrow::record_batch::RecordBatch;
use cache::{CacheError, Digest, Entry, ObjectWriter, Store};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::artifact;
use crate::event::Status;
use crate::fresh::key_document;
use crate::key::KeyDocument;
use crate::plan::{input_port, Plan};
use crate::stage::{
    Artifact, Context, Form, OutputFile, OutputSink, ProgressSink, ResumeStore, Stage,
};

/// One stage run, as it travels to whatever executes it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// What the key is computed from; [`Job::key`] is its hash.
    pub key_document: KeyDocument,
    /// The resolved parameters the kind runs with: the key document's, plus the location
    /// parameters it leaves out ([`Stage::location_params`]).
    pub params: Value,
    /// Every input artifact, in key order.
    pub inputs: Vec<JobInput>,
    /// Recompute even when the store has an entry, and start over rather than from a saved
    /// partial state.
    pub force: bool,
    /// How often a long stage saves the state it resumes from; `None`: never.
    pub save_every: Option<Duration>,
}

/// One input artifact of a job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JobInput {
    /// Its name in the key document: the port, or `port[{"seed":3}]` for a member of a
    /// gathered input.
    pub name: String,
    /// The stage kind's input port.
    pub port: String,
    pub digest: Digest,
    /// For a member of a gathered input: its axis values.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tags: Option<BTreeMap<String, Value>>,
}

impl Job {
    /// The job of stage `stage` of `plan` with the given input digests (by key-document name).
    /// `None` when an input has no digest yet.
    pub fn for_stage(
        plan: &Plan<'_>,
        stage: usize,
        digests: &BTreeMap<String, Digest>,
        force: bool,
        save_every: Option<Duration>,
    ) -> Option<Job> {
        let mut inputs = Vec::new();
        for slot in plan.input_slots(stage) {
            let digest = *digests.get(&slot.key)?;
            inputs.push(JobInput {
                name: slot.key,
                port: slot.port.to_string(),
                digest,
                tags: slot.tags.cloned(),
            });
        }
        let names = inputs.iter().map(|i| (i.name.clone(), i.digest.to_string())).collect();
        let key_document = key_document(&plan.stages[stage], names);
        let params = plan.stages[stage].params.clone();
        Some(Job { key_document, params, inputs, force, save_every })
    }

    /// The key of this run.
    pub fn key(&self) -> Digest {
        self.key_document.key()
    }
}

/// How a job ended.
#[derive(Debug)]
pub enum JobOutcome {
    /// It ran, or an entry was found (`status` says which).
    Done { key: Digest, status: Status, outputs: BTreeMap<String, Digest> },
    /// The kind failed (or broke its contract); `chain` is the error chain, outermost first.
    Failed { key: Digest, chain: Vec<String> },
    /// An input's bytes are stored but are not a valid artifact of its type.
    Undecodable { key: Digest, port: String, chain: Vec<String> },
    /// An input object is corrupt or missing: its producer must be recomputed.
    BadInput { input: String, digest: Digest, path: String },
    /// The store failed: the run cannot go on.
    Fatal(CacheError),
}

/// What a running job tells its caller besides progress.
pub struct JobEnv<'a> {
    /// Where the kind's progress goes.
    pub progress: Arc<dyn ProgressSink>,
    /// Called once the job holds its key's lease and starts computing (not when cached).
    pub on_start: &'a (dyn Fn() + Sync),
}

/// Runs `job` with `kind` against `store`. See the module docs for the steps.
pub fn execute(
    job: &Job,
    kind: &dyn Stage,
    store: &Arc<dyn Store>,
    env: &JobEnv<'_>,
) -> JobOutcome {
    attempt(job, kind, store, env).unwrap_or_else(JobOutcome::Fatal)
}

fn cached(job: &Job, store: &dyn Store, key: Digest) -> Result<Option<JobOutcome>, CacheError> {
    if job.force {
        return Ok(None);
    }
    match store.get_entry(&key)? {
        Some(entry) if store.has_outputs(&entry)? => {
            Ok(Some(JobOutcome::Done { key, status: Status::Cached, outputs: entry.outputs }))
        }
        _ => Ok(None),
    }
}

fn attempt(
    job: &Job,
    kind: &dyn Stage,
    store: &Arc<dyn Store>,
    env: &JobEnv<'_>,
) -> Result<JobOutcome, CacheError> {
    let key = job.key();
    let failed = |chain: Vec<String>| Ok(JobOutcome::Failed { key, chain });
    let doc = &job.key_document;
    if doc.kind != kind.kind() || doc.kind_version != kind.version() {
        return failed(vec![format!(
            "the job is for kind `{}` version {}, but this build has `{}` version {}",
            doc.kind,
            doc.kind_version,
            kind.kind(),
            kind.version()
        )]);
    }
    if let Some(done) = cached(job, store.as_ref(), key)? {
        return Ok(done);
    }
    let _lease = store.lease(&key)?;
    if let Some(done) = cached(job, store.as_ref(), key)? {
        return Ok(done);
    }
    (env.on_start)();
    let started = Instant::now();
    let (artifacts, stored) = match load_inputs(job, kind, store.as_ref(), key)? {
        Ok(a) => a,
        Err(outcome) => return Ok(outcome),
    };
    let scratch = match tempfile::Builder::new().prefix("pipeline-scratch-").tempdir() {
        Ok(d) => d,
        Err(e) => return failed(vec!["cannot create a scratch directory".into(), e.to_string()]),
    };
    if job.force {
        // Asked to recompute: start over rather than from an interrupted run's state.
        store.remove_partial(&key)?;
    }
    let sink = Arc::new(StoreSink { store: Arc::clone(store), done: Arc::default() });
    let mut ctx =
        Context::new(artifacts, doc.seed, env.progress.clone(), scratch.path().to_path_buf())
            .with_output_sink(Arc::clone(&sink) as Arc<dyn OutputSink>);
    for (port, table) in stored {
        ctx = ctx.with_stored_table(port, table);
    }
    if let Some(every) = job.save_every {
        let resume = StoreResume { store: Arc::clone(store), key };
        ctx = ctx.with_resume(Arc::new(resume), every);
    }
    let outputs = match catch_unwind(AssertUnwindSafe(|| kind.run(&job.params, &ctx))) {
        Ok(Ok(outputs)) => outputs,
        Ok(Err(e)) => return failed(error_chain(&e)),
        Err(panic) => {
            let text = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown panic".to_string());
            return failed(vec![format!("the stage panicked: {text} (this is a bug in pipeline)")]);
        }
    };
    // Each output goes to the store as it is encoded (tables row group by row group), or was
    // written there by the stage already (`Context::table_writer`).
    let written = ctx.written_outputs();
    if let Some(extra) = outputs
        .keys()
        .chain(written.iter())
        .find(|k| !kind.outputs().iter().any(|p| p.name == k.as_str()))
    {
        return failed(vec![format!(
            "the stage returned an undeclared output `{extra}` (this is a bug in the stage kind)"
        )]);
    }
    let mut digests = BTreeMap::new();
    for port in kind.outputs() {
        let digest = match (outputs.get(port.name), sink.take(port.name)) {
            (Some(Artifact::File(bytes)), None) if matches!(port.ty.form, Form::File { .. }) => {
                store.put_object(bytes)?
            }
            (Some(a), None) => {
                let writer = store.object_writer()?;
                match artifact::encode_into(a, &port.ty, writer) {
                    Ok(w) => w.commit()?,
                    Err(e) => {
                        let mut chain = vec![format!("output `{}`", port.name)];
                        chain.extend(error_chain(&e));
                        return failed(chain);
                    }
                }
            }
            (None, Some(writer)) => writer.commit()?,
            (Some(_), Some(_)) => {
                return failed(vec![format!(
                "the stage both returned and wrote output `{}` (this is a bug in the stage kind)",
                port.name
            )])
            }
            (None, None) => {
                return failed(vec![format!(
                    "the stage returned no output `{}` (this is a bug in the stage kind)",
                    port.name
                )])
            }
        };
        digests.insert(port.name.to_string(), digest);
    }
    let entry = Entry {
        key_document: doc.to_value(),
        outputs: digests.clone(),
        seconds: started.elapsed().as_secs_f64(),
        finished_unix: now_unix(),
        versions: BTreeMap::from([
            ("pipeline".to_string(), env!("CARGO_PKG_VERSION").to_string()),
            (format!("kind:{}", kind.kind()), kind.version().to_string()),
        ]),
    };
    store.put_entry(&key, &entry)?;
    store.remove_partial(&key)?;
    Ok(JobOutcome::Done { key, status: Status::Ran, outputs: digests })
}

type Inputs = (BTreeMap<String, Arc<Artifact>>, Vec<(String, artifact::TableFile)>);
/// The inputs, the outcome that stops the job, or a failure of the store.
type Loaded = Result<Result<Inputs, JobOutcome>, CacheError>;

/// The decoded inputs by port (gathered members as one table) and the table inputs the kind
/// reads in parts ([`Stage::streamed_inputs`]: left in their file, checked against the digest,
/// decoded row group by row group), or the outcome that stops the job: a corrupt or missing
/// object, or bytes that are not an artifact of the port's type.
fn load_inputs(job: &Job, kind: &dyn Stage, store: &dyn Store, key: Digest) -> Loaded {
    let mut artifacts = BTreeMap::new();
    let mut stored = Vec::new();
    let mut gathered: BTreeMap<&str, Vec<(&artifact::Tags, RecordBatch)>> = BTreeMap::new();
    for input in &job.inputs {
        let port = input.port.as_str();
        let Some(ty) = input_port(kind, port).map(|p| p.ty) else {
            let chain = vec![format!("kind `{}` has no input port `{port}`", kind.kind())];
            return Ok(Err(JobOutcome::Failed { key, chain }));
        };
        let bad_input = |e: CacheError| -> Loaded {
            match e {
                CacheError::Corrupt { digest, path }
                | CacheError::MissingObject { digest, path } => {
                    let path = path.display().to_string();
                    Ok(Err(JobOutcome::BadInput { input: input.name.clone(), digest, path }))
                }
                e => Err(e),
            }
        };
        let undecodable = |e: artifact::ArtifactError| -> Loaded {
            let mut chain = vec![format!("input `{port}` (object {})", input.digest)];
            chain.extend(error_chain(&e));
            Ok(Err(JobOutcome::Undecodable { key, port: port.to_string(), chain }))
        };
        let streamed = kind.streamed_inputs().contains(&port);
        if ty.form == Form::Table && streamed && input.tags.is_none() {
            let file = match store.open_object(&input.digest) {
                Ok(f) => f,
                Err(e) => return bad_input(e),
            };
            match artifact::TableFile::open(file).and_then(|t| t.check_type(&ty).map(|()| t)) {
                Ok(t) => stored.push((port.to_string(), t)),
                Err(e) => return undecodable(e),
            }
            continue;
        }
        let bytes = match store.get_object(&input.digest) {
            Ok(b) => b,
            Err(e) => return bad_input(e),
        };
        match (artifact::decode(bytes, &ty), &input.tags) {
            (Ok(Artifact::Table(t)), Some(tags)) => {
                gathered.entry(port).or_default().push((tags, t))
            }
            (Ok(a), _) => {
                artifacts.insert(port.to_string(), Arc::new(a));
            }
            (Err(e), _) => return undecodable(e),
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
                return Ok(Err(JobOutcome::Failed { key, chain }));
            }
        }
    }
    Ok(Ok((artifacts, stored)))
}

/// Where a stage's streamed outputs go: objects being written to the store, hashed as they are
/// written, committed under their digest once the stage has succeeded (dropped, and so removed,
/// when it fails).
struct StoreSink {
    store: Arc<dyn Store>,
    done: Arc<Mutex<BTreeMap<String, ObjectWriter>>>,
}

impl StoreSink {
    fn take(&self, port: &str) -> Option<ObjectWriter> {
        self.done.lock().ok()?.remove(port)
    }
}

impl OutputSink for StoreSink {
    fn create(&self, port: &str) -> std::io::Result<Box<dyn OutputFile>> {
        let writer = self.store.object_writer().map_err(std::io::Error::other)?;
        Ok(Box::new(StoreFile { port: port.to_string(), writer, done: Arc::clone(&self.done) }))
    }
}

struct StoreFile {
    port: String,
    writer: ObjectWriter,
    done: Arc<Mutex<BTreeMap<String, ObjectWriter>>>,
}

impl Write for StoreFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.writer.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.writer.flush()
    }
}

impl OutputFile for StoreFile {
    fn finish(self: Box<Self>) -> std::io::Result<()> {
        let mut done = self.done.lock().map_err(|_| std::io::Error::other("poisoned"))?;
        done.insert(self.port, self.writer);
        Ok(())
    }
}

/// A stage's resumable state, kept in the store under its key (see [`Store::put_partial`]).
struct StoreResume {
    store: Arc<dyn Store>,
    key: Digest,
}

impl ResumeStore for StoreResume {
    fn load(&self) -> Option<Vec<u8>> {
        // An unreadable state only costs the time it would have saved.
        self.store.get_partial(&self.key).ok().flatten()
    }

    fn save(&self, state: &[u8]) -> Result<(), String> {
        self.store.put_partial(&self.key, state).map_err(|e| e.to_string())
    }
}

pub(crate) fn now_unix() -> u64 {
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
