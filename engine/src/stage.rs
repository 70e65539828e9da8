//! The stage interface: what a stage kind declares (kind, version, typed parameters with
//! defaults, typed input and output ports) and what it receives when it runs (a [`Context`]
//! with its inputs, seed, a progress handle, a scratch directory and a place to save the state
//! it resumes from after an interruption).
//!
//! A kind implements the typed trait [`StageKind`]; the engine works with the object-safe
//! [`Stage`] that [`Registry::register`] wraps around it. The engine never names a concrete kind.

use std::collections::BTreeMap;
use std::marker::PhantomData;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use arrow::record_batch::RecordBatch;
use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde::Serialize;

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

/// What a running stage sees. Built by the engine (or by `exec` and tests through
/// [`Context::new`]).
pub struct Context {
    inputs: BTreeMap<String, Arc<Artifact>>,
    seed: u64,
    progress: Arc<dyn ProgressSink>,
    scratch: PathBuf,
    /// Where to save resumable state and how often; `None`: the run saves nothing.
    resume: Option<(Arc<dyn ResumeStore>, Duration)>,
}

impl Context {
    pub fn new(
        inputs: BTreeMap<String, Arc<Artifact>>,
        seed: u64,
        progress: Arc<dyn ProgressSink>,
        scratch: PathBuf,
    ) -> Self {
        Self { inputs, seed, progress, scratch, resume: None }
    }

    /// The same context with a place to save resumable state, saved at most every
    /// `save_every` (`Duration::ZERO`: whenever the stage offers).
    pub fn with_resume(mut self, store: Arc<dyn ResumeStore>, save_every: Duration) -> Self {
        self.resume = Some((store, save_every));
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

    /// The artifact connected to `port`, if any.
    pub fn get(&self, port: &str) -> Option<&Artifact> {
        self.inputs.get(port).map(|a| a.as_ref())
    }

    /// The table connected to `port`.
    pub fn table(&self, port: &str) -> Result<&RecordBatch, StageError> {
        match self.get(port) {
            Some(Artifact::Table(t)) => Ok(t),
            _ => Err(StageError::MissingInput(port.to_string())),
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

    /// Every connected input by name, in name order (for variadic ports).
    pub fn inputs(&self) -> impl Iterator<Item = (&str, &Artifact)> {
        self.inputs.iter().map(|(k, v)| (k.as_str(), v.as_ref()))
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

    /// Top-level parameters that say where data lives rather than what it is (the folder
    /// `load_meshes` reads): left out of the key, which then relies on
    /// [`fingerprint`](Self::fingerprint) for what was read, so that moving the data recomputes
    /// nothing.
    const LOCATION_PARAMS: &'static [&'static str] = &[];

    /// What a run with these parameters needs from a cluster node by default (a pipeline's
    /// `resources:` block overrides it): one core and no GPU unless the kind says otherwise
    /// (training on `device: cuda` asks for a GPU).
    fn needs(_params: &Self::Params) -> Needs {
        Needs::default()
    }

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

/// What one run of a kind needs from a cluster node, by default.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Needs {
    pub cpus: u32,
    pub gpus: u32,
}

impl Default for Needs {
    fn default() -> Self {
        Self { cpus: 1, gpus: 0 }
    }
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
    /// The JSON schema of the parameters (types, defaults, docs).
    fn params_schema(&self) -> serde_json::Value;
    /// The default parameters, fully written out.
    fn defaults(&self) -> serde_json::Value;
    /// Parse, apply defaults and validate; the result is canonical.
    fn resolve(&self, raw: &serde_json::Value) -> Result<serde_json::Value, ParamError>;
    /// See [`StageKind::fingerprint`].
    fn fingerprint(&self, params: &serde_json::Value) -> Result<Option<String>, StageError>;
    /// See [`StageKind::LOCATION_PARAMS`].
    fn location_params(&self) -> &'static [&'static str];
    /// See [`StageKind::needs`]; parameters that do not parse need the defaults.
    fn needs(&self, params: &serde_json::Value) -> Needs;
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
    fn location_params(&self) -> &'static [&'static str] {
        K::LOCATION_PARAMS
    }
    fn needs(&self, params: &serde_json::Value) -> Needs {
        Self::parse(params).map(|p| K::needs(&p)).unwrap_or_default()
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
