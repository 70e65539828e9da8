//! The stage interface: what a stage kind declares (kind, version, typed parameters with
//! defaults, typed input and output ports) and what it receives when it runs (a [`Context`]
//! with its inputs, seed, a progress handle, a scratch directory and a place to save the state
//! it resumes from after an interruption).
//!
//! A kind implements the typed trait [`StageKind`]; the engine works with the object-safe
//! [`Stage`] that [`Registry::register`] wraps around it. The engine never names a concrete kind.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::marker::PhantomData;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use arrow::datatypes::SchemaRef;
use arrow::record_batch::RecordBatch;
use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::artifact::{TableEncoder, TableFile};

/// How an artifact is stored: an Arrow table (Parquet in the cache) or an opaque file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Form {
    /// An Arrow record batch, stored as Parquet.
    Table,
    /// Bytes stored as they are; the extension is used when the file leaves the cache.
    File { extension: &'static str },
}

/// The type of an artifact as ports declare it. Two ports connect only when their types are
/// equal; the name and schema version are written into a table's Parquet metadata.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ArtifactType {
    pub name: &'static str,
    pub form: Form,
    /// Bumped whenever the columns or their meaning change.
    pub version: u32,
}

/// One input or output port of a stage kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Port {
    pub name: &'static str,
    pub ty: ArtifactType,
    /// An input that may be left unconnected (ignored for outputs).
    pub optional: bool,
    /// A variadic input: the pipeline may connect any number of inputs of this type under names
    /// of its choosing (for example the named series of `histogram`); `name` is then only the
    /// documented placeholder. Ignored for outputs.
    pub variadic: bool,
    pub doc: &'static str,
}

impl Port {
    /// A required port.
    pub const fn new(name: &'static str, ty: ArtifactType, doc: &'static str) -> Self {
        Self { name, ty, optional: false, variadic: false, doc }
    }

    /// An input port that may be left unconnected.
    pub const fn optional(name: &'static str, ty: ArtifactType, doc: &'static str) -> Self {
        Self { name, ty, optional: true, variadic: false, doc }
    }

    /// A variadic input port (any names, at least one connection).
    pub const fn variadic(name: &'static str, ty: ArtifactType, doc: &'static str) -> Self {
        Self { name, ty, optional: false, variadic: true, doc }
    }
}

/// An artifact in memory.
#[derive(Clone, Debug, PartialEq)]
pub enum Artifact {
    Table(RecordBatch),
    File(Vec<u8>),
}

/// What a stage returns: one artifact per output port, by port name.
pub type Outputs = BTreeMap<String, Artifact>;

/// A parameter that failed validation. `path` is the dotted parameter path inside `with`
/// (`"batch_size"`, `"quality.samples"`), so that the engine can point at its line and column.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("parameter `{path}`: {message}")]
pub struct ParamError {
    pub path: String,
    pub message: String,
}

impl ParamError {
    pub fn new(path: impl Into<String>, message: impl Into<String>) -> Self {
        Self { path: path.into(), message: message.into() }
    }
}

/// Why a stage run failed. Domain errors are wrapped with [`StageError::other`], which keeps
/// their source chain for the report.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// The input port is not connected or holds the wrong form (a bug in pipeline once `check`
    /// has passed, but stages run through `exec` too).
    #[error("input `{0}` is missing")]
    MissingInput(String),
    /// An input artifact does not have the expected schema or content (names the row when it can).
    #[error("input `{port}`: {message}")]
    BadInput { port: String, message: String },
    /// Bad data or a failed computation, described by the stage.
    #[error("{0}")]
    Failed(String),
    #[error(transparent)]
    Other(Box<dyn std::error::Error + Send + Sync + 'static>),
}

impl StageError {
    pub fn other(error: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Other(Box::new(error))
    }

    pub fn failed(message: impl Into<String>) -> Self {
        Self::Failed(message.into())
    }

    pub fn bad_input(port: impl Into<String>, message: impl Into<String>) -> Self {
        Self::BadInput { port: port.into(), message: message.into() }
    }
}

/// Receives progress from a running stage. The engine turns it into events and bars.
pub trait ProgressSink: Send + Sync {
    /// The amount of work, in the stage's own units (iterations, objects).
    fn set_total(&self, total: u64);
    /// `delta` more units done.
    fn advance(&self, delta: u64);
    /// A short status text (for example the current losses).
    fn message(&self, text: &str);
}

/// A sink that drops everything: for `exec`, tests and benchmarks.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoProgress;

impl ProgressSink for NoProgress {
    fn set_total(&self, _total: u64) {}
    fn advance(&self, _delta: u64) {}
    fn message(&self, _text: &str) {}
}

/// Where a long stage keeps the state it resumes from when a run is interrupted (killed,
/// out of time, a failing machine). The engine keeps it in the cache under the stage's key and
/// removes it once the stage's outputs are stored, so it can only ever be resumed by a run with
/// the same kind version, parameters, inputs and seed.
pub trait ResumeStore: Send + Sync {
    /// What the last unfinished run of this key saved, if anything.
    fn load(&self) -> Option<Vec<u8>>;
    /// Replaces the saved state.
    fn save(&self, state: &[u8]) -> Result<(), String>;
}

/// Where the tables a stage writes with [`Context::table_writer`] go: the engine gives each run
/// one (a temporary file in the cache, hashed while written; a file beside `exec`'s outputs);
/// [`Context::new`] keeps them in memory ([`MemorySink`]).
pub trait OutputSink: Send + Sync {
    /// A fresh place for the bytes of output `port`.
    fn create(&self, port: &str) -> std::io::Result<Box<dyn OutputFile>>;
}

/// The bytes of one output on their way to an [`OutputSink`].
pub trait OutputFile: Write + Send {
    /// Called once after the last byte: the sink keeps the output for the engine to store.
    fn finish(self: Box<Self>) -> std::io::Result<()>;
}

/// An [`OutputSink`] that keeps every output in memory (tests, library runs).
#[derive(Default)]
pub struct MemorySink {
    done: Arc<Mutex<BTreeMap<String, Vec<u8>>>>,
}

impl MemorySink {
    /// The finished bytes of output `port`, once.
    pub fn take(&self, port: &str) -> Option<Vec<u8>> {
        self.done.lock().ok()?.remove(port)
    }
}

impl OutputSink for MemorySink {
    fn create(&self, port: &str) -> std::io::Result<Box<dyn OutputFile>> {
        Ok(Box::new(MemoryFile {
            port: port.to_string(),
            bytes: Vec::new(),
            done: Arc::clone(&self.done),
        }))
    }
}

struct MemoryFile {
    port: String,
    bytes: Vec<u8>,
    done: Arc<Mutex<BTreeMap<String, Vec<u8>>>>,
}

impl Write for MemoryFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.bytes.extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl OutputFile for MemoryFile {
    fn finish(self: Box<Self>) -> std::io::Result<()> {
        let mut done = self.done.lock().map_err(|_| std::io::Error::other("poisoned"))?;
        done.insert(self.port, self.bytes);
        Ok(())
    }
}

/// A stored table input, decoded only as far as the stage asks.
struct StoredInput {
    file: TableFile,
    /// The whole table, when the stage asks for it through [`Context::table`] or [`Context::get`].
    loaded: OnceLock<Result<Arc<Artifact>, String>>,
}

impl StoredInput {
    fn load(&self) -> &Result<Arc<Artifact>, String> {
        self.loaded.get_or_init(|| {
            self.file
                .read_all()
                .map(|t| Arc::new(Artifact::Table(t)))
                .map_err(|e| crate::exec::error_chain(&e).join(": "))
        })
    }
}

/// What a running stage sees. Built by the engine (or by `exec` and tests through
/// [`Context::new`]).
pub struct Context {
    inputs: BTreeMap<String, Arc<Artifact>>,
    /// Table inputs handed over as files ([`StageKind::STREAMED_INPUTS`]).
    stored: BTreeMap<String, StoredInput>,
    seed: u64,
    progress: Arc<dyn ProgressSink>,
    scratch: PathBuf,
    /// Where to save resumable state and how often; `None`: the run saves nothing.
    resume: Option<(Arc<dyn ResumeStore>, Duration)>,
    sink: Arc<dyn OutputSink>,
    /// The sink when it is the default in-memory one (for [`Context::take_written`]).
    memory: Option<Arc<MemorySink>>,
    /// Outputs written through [`Context::table_writer`] and finished.
    written: Mutex<BTreeSet<String>>,
}

impl Context {
    pub fn new(
        inputs: BTreeMap<String, Arc<Artifact>>,
        seed: u64,
        progress: Arc<dyn ProgressSink>,
        scratch: PathBuf,
    ) -> Self {
        let memory = Arc::new(MemorySink::default());
        Self {
            inputs,
            stored: BTreeMap::new(),
            seed,
            progress,
            scratch,
            resume: None,
            sink: Arc::clone(&memory) as Arc<dyn OutputSink>,
            memory: Some(memory),
            written: Mutex::new(BTreeSet::new()),
        }
    }

    /// The same context with a place to save resumable state, saved at most every
    /// `save_every` (`Duration::ZERO`: whenever the stage offers).
    pub fn with_resume(mut self, store: Arc<dyn ResumeStore>, save_every: Duration) -> Self {
        self.resume = Some((store, save_every));
        self
    }

    /// The same context with the input `port` read from a stored table, row group by row group
    /// through [`Context::table_reader`] (or whole, on the first [`Context::table`]).
    pub fn with_stored_table(mut self, port: impl Into<String>, file: TableFile) -> Self {
        self.stored.insert(port.into(), StoredInput { file, loaded: OnceLock::new() });
        self
    }

    /// The same context with streamed outputs going to `sink` instead of memory.
    pub fn with_output_sink(mut self, sink: Arc<dyn OutputSink>) -> Self {
        self.sink = sink;
        self.memory = None;
        self
    }

    /// A context with the given inputs, no progress and the system temp dir as scratch.
    pub fn for_test(inputs: impl IntoIterator<Item = (String, Artifact)>, seed: u64) -> Self {
        Self::new(
            inputs.into_iter().map(|(k, v)| (k, Arc::new(v))).collect(),
            seed,
            Arc::new(NoProgress),
            std::env::temp_dir(),
        )
    }

    /// The artifact connected to `port`, if any. A stored table is decoded whole on the first
    /// call; when that fails this says `None` and [`Context::table`] says why.
    pub fn get(&self, port: &str) -> Option<&Artifact> {
        match self.inputs.get(port) {
            Some(a) => Some(a.as_ref()),
            None => self.stored.get(port)?.load().as_ref().ok().map(|a| a.as_ref()),
        }
    }

    /// The table connected to `port`.
    pub fn table(&self, port: &str) -> Result<&RecordBatch, StageError> {
        if let Some(stored) = self.stored.get(port) {
            return match stored.load() {
                Ok(a) => match a.as_ref() {
                    Artifact::Table(t) => Ok(t),
                    Artifact::File(_) => Err(StageError::MissingInput(port.to_string())),
                },
                Err(message) => Err(StageError::bad_input(port, message.clone())),
            };
        }
        match self.get(port) {
            Some(Artifact::Table(t)) => Ok(t),
            _ => Err(StageError::MissingInput(port.to_string())),
        }
    }

    /// The table connected to `port`, to read in parts: row group by row group when it is
    /// stored, in one part when it is in memory.
    pub fn table_reader(&self, port: &str) -> Result<TableReader<'_>, StageError> {
        let source = match (self.stored.get(port), self.inputs.get(port).map(|a| a.as_ref())) {
            (Some(stored), _) => ReaderSource::Stored(&stored.file),
            (None, Some(Artifact::Table(t))) => ReaderSource::Memory(t),
            _ => return Err(StageError::MissingInput(port.to_string())),
        };
        Ok(TableReader { port: port.to_string(), source })
    }

    /// The table connected to an optional `port`, or `None` when it is not connected.
    pub fn optional_table(&self, port: &str) -> Result<Option<&RecordBatch>, StageError> {
        if self.inputs.contains_key(port) || self.stored.contains_key(port) {
            self.table(port).map(Some)
        } else {
            Ok(None)
        }
    }

    /// The file connected to `port`.
    pub fn file(&self, port: &str) -> Result<&[u8], StageError> {
        match self.get(port) {
            Some(Artifact::File(b)) => Ok(b),
            _ => Err(StageError::MissingInput(port.to_string())),
        }
    }

    /// The file connected to an optional `port`, or `None` when it is not connected.
    pub fn optional_file(&self, port: &str) -> Option<&[u8]> {
        match self.get(port) {
            Some(Artifact::File(b)) => Some(b),
            _ => None,
        }
    }

    /// Every connected input by name, in name order (for variadic ports). Stored tables are
    /// decoded whole; one that cannot be is left out (its port's [`Context::table`] says why).
    pub fn inputs(&self) -> impl Iterator<Item = (&str, &Artifact)> {
        let mut all: Vec<(&str, &Artifact)> =
            self.inputs.iter().map(|(k, v)| (k.as_str(), v.as_ref())).collect();
        for (k, v) in &self.stored {
            if let Ok(a) = v.load() {
                all.push((k.as_str(), a.as_ref()));
            }
        }
        all.sort_by(|a, b| a.0.cmp(b.0));
        all.into_iter()
    }

    /// Starts writing the table of output `port` (of type `ty`, with `schema`, its metadata
    /// included) row group by row group, instead of returning it in [`Outputs`]: the stage pushes
    /// batches in row order and calls [`TableWriter::finish`]; the engine stores the result.
    /// The bytes are those that returning the whole table would give.
    pub fn table_writer(
        &self,
        port: &str,
        ty: ArtifactType,
        schema: SchemaRef,
    ) -> Result<TableWriter<'_>, StageError> {
        let fail = |message: String| StageError::failed(format!("output `{port}`: {message}"));
        let out = self.sink.create(port).map_err(|e| fail(e.to_string()))?;
        let encoder = TableEncoder::new(out, schema, &ty)
            .map_err(|e| fail(crate::exec::error_chain(&e).join(": ")))?;
        Ok(TableWriter { ctx: self, port: port.to_string(), encoder })
    }

    /// The outputs written through [`Context::table_writer`] and finished, in name order.
    pub fn written_outputs(&self) -> Vec<String> {
        self.written.lock().map(|w| w.iter().cloned().collect()).unwrap_or_default()
    }

    /// The bytes of the finished output `port` written through [`Context::table_writer`], when
    /// the context keeps outputs in memory (its default; once).
    pub fn take_written(&self, port: &str) -> Option<Vec<u8>> {
        self.memory.as_ref()?.take(port)
    }

    /// The stage's seed (the pipeline's `seed`, or the stage's own `seed:` when it sets one).
    pub fn seed(&self) -> u64 {
        self.seed
    }

    pub fn progress(&self) -> &dyn ProgressSink {
        self.progress.as_ref()
    }

    /// The state an interrupted run of this stage saved with [`Context::save_state`], if any.
    /// The stage must check that it makes sense (it was written by the same kind version) and
    /// must produce, from it, exactly the outputs an uninterrupted run would.
    pub fn resume_state(&self) -> Option<Vec<u8>> {
        self.resume.as_ref().and_then(|(store, _)| store.load())
    }

    /// Whether a state saved now would be due: saving is configured and `last_save` (the
    /// stage's start or its previous save) lies at least the interval back.
    pub fn save_due(&self, last_save: Instant) -> bool {
        self.resume.as_ref().is_some_and(|(_, every)| last_save.elapsed() >= *every)
    }

    /// Replaces the saved state of this stage (see [`Context::resume_state`]).
    /// Does nothing when the run saves nothing.
    pub fn save_state(&self, state: &[u8]) -> Result<(), StageError> {
        let Some((store, _)) = &self.resume else { return Ok(()) };
        store
            .save(state)
            .map_err(|e| StageError::failed(format!("cannot save the state to resume from: {e}")))
    }

    /// A directory private to this run, removed afterwards.
    pub fn scratch_dir(&self) -> &Path {
        &self.scratch
    }
}

/// A table input read in parts (see [`Context::table_reader`]).
pub struct TableReader<'a> {
    port: String,
    source: ReaderSource<'a>,
}

enum ReaderSource<'a> {
    Memory(&'a RecordBatch),
    Stored(&'a TableFile),
}

impl TableReader<'_> {
    /// The schema of every part (with the table's metadata).
    pub fn schema(&self) -> SchemaRef {
        match &self.source {
            ReaderSource::Memory(t) => t.schema(),
            ReaderSource::Stored(f) => Arc::clone(f.schema()),
        }
    }

    pub fn num_rows(&self) -> usize {
        match &self.source {
            ReaderSource::Memory(t) => t.num_rows(),
            ReaderSource::Stored(f) => f.num_rows(),
        }
    }

    /// The number of parts.
    pub fn num_parts(&self) -> usize {
        match &self.source {
            ReaderSource::Memory(_) => 1,
            ReaderSource::Stored(f) => f.num_row_groups(),
        }
    }

    /// Part `index`, decoded.
    pub fn part(&self, index: usize) -> Result<RecordBatch, StageError> {
        match &self.source {
            ReaderSource::Memory(t) => Ok((*t).clone()),
            ReaderSource::Stored(f) => f.row_group(index).map_err(|e| {
                StageError::bad_input(&self.port, crate::exec::error_chain(&e).join(": "))
            }),
        }
    }

    /// Every part in row order, each decoded when reached.
    pub fn parts(&self) -> impl Iterator<Item = Result<RecordBatch, StageError>> + '_ {
        (0..self.num_parts()).map(|i| self.part(i))
    }
}

/// An output table written in parts (see [`Context::table_writer`]).
pub struct TableWriter<'a> {
    ctx: &'a Context,
    port: String,
    encoder: TableEncoder<Box<dyn OutputFile>>,
}

impl TableWriter<'_> {
    /// Appends the rows of `batch` (the table's columns; its schema metadata is not looked at).
    pub fn write(&mut self, batch: &RecordBatch) -> Result<(), StageError> {
        self.encoder.write(batch).map_err(|e| self.error(&e))
    }

    /// Completes the table; the engine stores it as the output.
    pub fn finish(self) -> Result<(), StageError> {
        let port = self.port.clone();
        let fail = |message: String| StageError::failed(format!("output `{port}`: {message}"));
        let out =
            self.encoder.finish().map_err(|e| fail(crate::exec::error_chain(&e).join(": ")))?;
        out.finish().map_err(|e| fail(e.to_string()))?;
        if let Ok(mut w) = self.ctx.written.lock() {
            w.insert(self.port);
        }
        Ok(())
    }

    fn error(&self, e: &crate::artifact::ArtifactError) -> StageError {
        StageError::failed(format!(
            "output `{}`: {}",
            self.port,
            crate::exec::error_chain(e).join(": ")
        ))
    }
}

/// A stage kind, written once per file in the `stages` crate.
///
/// `Params` is the `with:` block: a serde struct with `#[serde(default, deny_unknown_fields)]`,
/// `Default` giving the documented defaults, and doc comments on each field (they become the
/// help text of `pipeline stages` through its JSON schema).
pub trait StageKind: Send + Sync + 'static {
    type Params: Serialize + DeserializeOwned + Default + JsonSchema + Send + Sync;
    /// The name written after `kind:`.
    const KIND: &'static str;
    /// The implementation version: bump it whenever the outputs for the same inputs change.
    const VERSION: u32;
    /// One line for `pipeline stages`.
    const DOC: &'static str;
    const INPUTS: &'static [Port];
    const OUTPUTS: &'static [Port];
    /// Input ports (table-typed) the kind reads in parts through [`Context::table_reader`]: the
    /// engine hands them over as stored files read row group by row group, instead of decoding
    /// them whole before the run, so that memory grows with a row group, not with the table.
    const STREAMED_INPUTS: &'static [&'static str] = &[];

    /// Range checks beyond what the types express (powers of two, batch ≥ 2, …).
    fn validate(_params: &Self::Params) -> Result<(), ParamError> {
        Ok(())
    }

    /// A digest of what the stage reads from outside the cache (for example the mesh files of
    /// `load_meshes`), mixed into the key so that the stage re-runs when those files change.
    /// `None` (the default) for stages that read only their inputs.
    fn fingerprint(_params: &Self::Params) -> Result<Option<String>, StageError> {
        Ok(None)
    }

    /// Compute the outputs. Must be deterministic in (params, inputs, seed) whatever the
    /// thread count.
    fn run(params: &Self::Params, ctx: &Context) -> Result<Outputs, StageError>;
}

/// The object-safe face of a [`StageKind`], as the engine sees it. Parameters travel as JSON
/// values: `resolve` turns the pipeline's `with:` block into the canonical, defaults-applied
/// document that goes into the key.
pub trait Stage: Send + Sync {
    fn kind(&self) -> &'static str;
    fn version(&self) -> u32;
    fn doc(&self) -> &'static str;
    fn inputs(&self) -> &'static [Port];
    fn outputs(&self) -> &'static [Port];
    /// See [`StageKind::STREAMED_INPUTS`].
    fn streamed_inputs(&self) -> &'static [&'static str];
    /// The JSON schema of the parameters (types, defaults, docs).
    fn params_schema(&self) -> serde_json::Value;
    /// The default parameters, fully written out.
    fn defaults(&self) -> serde_json::Value;
    /// Parse, apply defaults and validate; the result is canonical.
    fn resolve(&self, raw: &serde_json::Value) -> Result<serde_json::Value, ParamError>;
    /// See [`StageKind::fingerprint`].
    fn fingerprint(&self, params: &serde_json::Value) -> Result<Option<String>, StageError>;
    /// Run on resolved parameters.
    fn run(&self, params: &serde_json::Value, ctx: &Context) -> Result<Outputs, StageError>;
}

struct Typed<K>(PhantomData<fn() -> K>);

impl<K: StageKind> Typed<K> {
    fn parse(raw: &serde_json::Value) -> Result<K::Params, ParamError> {
        serde_json::from_value(raw.clone()).map_err(|e| param_error_from_serde(&e.to_string()))
    }
}

/// serde messages look like "unknown field `x`, expected one of …" or "invalid type: …";
/// the path is filled in by the engine, which knows where the failing key sits.
fn param_error_from_serde(message: &str) -> ParamError {
    let path = message
        .strip_prefix("unknown field `")
        .and_then(|rest| rest.split('`').next())
        .unwrap_or_default();
    ParamError::new(path, message)
}

impl<K: StageKind> Stage for Typed<K> {
    fn kind(&self) -> &'static str {
        K::KIND
    }
    fn version(&self) -> u32 {
        K::VERSION
    }
    fn doc(&self) -> &'static str {
        K::DOC
    }
    fn inputs(&self) -> &'static [Port] {
        K::INPUTS
    }
    fn outputs(&self) -> &'static [Port] {
        K::OUTPUTS
    }
    fn streamed_inputs(&self) -> &'static [&'static str] {
        K::STREAMED_INPUTS
    }
    fn params_schema(&self) -> serde_json::Value {
        serde_json::to_value(schemars::schema_for!(K::Params)).unwrap_or_default()
    }
    fn defaults(&self) -> serde_json::Value {
        serde_json::to_value(K::Params::default()).unwrap_or_default()
    }
    fn resolve(&self, raw: &serde_json::Value) -> Result<serde_json::Value, ParamError> {
        let params = Self::parse(raw)?;
        K::validate(&params)?;
        serde_json::to_value(&params).map_err(|e| ParamError::new("", e.to_string()))
    }
    fn fingerprint(&self, params: &serde_json::Value) -> Result<Option<String>, StageError> {
        K::fingerprint(&Self::parse(params).map_err(StageError::other)?)
    }
    fn run(&self, params: &serde_json::Value, ctx: &Context) -> Result<Outputs, StageError> {
        let params = Self::parse(params).map_err(StageError::other)?;
        K::run(&params, ctx)
    }
}

/// The table of stage kinds. The `stages` crate fills it; the engine only looks kinds up.
#[derive(Default)]
pub struct Registry {
    kinds: BTreeMap<&'static str, Box<dyn Stage>>,
}

impl Registry {
    /// Add a kind. Registering one name twice is a bug in pipeline.
    pub fn register<K: StageKind>(&mut self) -> &mut Self {
        let previous = self.kinds.insert(K::KIND, Box::new(Typed::<K>(PhantomData)));
        assert!(
            previous.is_none(),
            "stage kind `{}` registered twice: this is a bug in pipeline",
            K::KIND
        );
        self
    }

    pub fn get(&self, kind: &str) -> Option<&dyn Stage> {
        self.kinds.get(kind).map(|k| k.as_ref())
    }

    /// Every kind, in name order.
    pub fn iter(&self) -> impl Iterator<Item = &dyn Stage> {
        self.kinds.values().map(|k| k.as_ref())
    }

    /// The registered kind names closest to `name` within edit distance 3, best first.
    pub fn suggest(&self, name: &str) -> Option<&'static str> {
        self.kinds
            .keys()
            .map(|k| (strsim::damerau_levenshtein(k, name), *k))
            .filter(|(d, _)| *d <= 3)
            .min()
            .map(|(_, k)| k)
    }
}
