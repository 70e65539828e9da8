//! The engine: pipeline files parsed into spec types, validated into a plan (a petgraph DAG),
//! keyed with blake3, checked for freshness and executed in parallel on a rayon pool.
//! It knows no concrete stage kind: kinds come in through a [`stage::Registry`].
//!
//! The steps have their own modules and types: [`load`] (text → [`spec`] types and the
//! [`locate`] positions), [`plan`] (validation and [`matrix`] expansion → [`Plan`]), [`key`]
//! (key documents), [`fresh`] (what is stale and why), [`failure`] (what the last failed run
//! said), [`exec`] (the coordinator and its [`event`]s), and [`artifact`] (tables ⇄ Parquet
//! bytes).

pub mod artifact;
pub mod diag;
pub mod event;
pub mod exec;
pub mod failure;
pub mod fresh;
pub mod key;
pub mod load;
pub mod locate;
pub mod matrix;
pub mod overrides;
pub mod plan;
pub mod spec;
pub mod stage;

pub use diag::{Diagnostic, Diagnostics};
pub use event::{Event, Status, SummaryStage};
pub use exec::{execute, run, ExecError, Executor, Job, JobOutcome, RunOptions, RunReport};
pub use fresh::{assess, Reason, StageState};
pub use key::{KeyDocument, KEY_FORMAT};
pub use load::{load_file, load_str, Document};
pub use overrides::Override;
pub use plan::{plan, Input, Plan, PlannedStage, Source};
pub use stage::{
    Artifact, ArtifactType, Context, Form, MemorySink, Needs, NoProgress, OutputFile, OutputSink,
    Outputs, ParamError, Port, ProgressSink, Registry, ResumeStore, Stage, StageError, StageKind,
    TableReader, TableWriter,
};
