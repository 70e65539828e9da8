//! The pipeline file as written: serde structs that mirror the YAML and hold no logic.
//! [`crate::plan`] turns them into a validated plan.

use std::collections::BTreeMap;

use serde::Deserialize;

/// A whole pipeline file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineSpec {
    /// Names the pipeline in the cache's "last run" references.
    pub name: String,
    /// The default seed of every stage.
    #[serde(default)]
    pub seed: Option<u64>,
    pub stages: BTreeMap<String, StageSpec>,
    /// `stage.port` → path, copied out of the cache after a successful run.
    #[serde(default)]
    pub outputs: BTreeMap<String, String>,
}

/// One entry of `stages:`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageSpec {
    pub kind: String,
    /// Input port → `stage.port`.
    #[serde(default)]
    pub inputs: BTreeMap<String, String>,
    /// The kind's parameters, as written (checked by the kind).
    #[serde(default)]
    pub with: Option<serde_json::Value>,
    /// Overrides the pipeline's seed for this stage.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Sweep axes: axis name → list of values (checked by [`crate::matrix`]); the stage
    /// expands into one instance per combination.
    #[serde(default)]
    pub matrix: Option<serde_json::Value>,
}
