//! The engine: pipeline files parsed into spec types, validated into a plan (a petgraph DAG),
//! keyed with blake3, checked for freshness and executed in parallel on a rayon pool.
//! It knows no concrete stage kind: kinds come in through a [`stage::Registry`].

pub mod stage;

pub use stage::{
    Artifact, ArtifactType, Context, Form, NoProgress, Outputs, ParamError, Port, ProgressSink,
    Registry, Stage, StageError, StageKind,
};
