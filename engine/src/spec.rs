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
    /// What a run needs from a cluster node (`--executor slurm`); not part of the key.
    #[serde(default)]
    pub resources: Resources,
}

/// A stage's `resources:` block: what its cluster job asks for. Unset fields take the kind's
/// defaults ([`crate::Stage::needs`]) or the scheduler's.
#[derive(Clone, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Resources {
    /// CPU cores (`--cpus-per-task`).
    pub cpus: Option<u32>,
    /// Memory, as Slurm writes it (`--mem`, e.g. `4G`).
    pub mem: Option<String>,
    /// Time limit, as Slurm writes it (`--time`, e.g. `2:00:00`).
    pub time: Option<String>,
    /// GPUs (`--gres=gpu:N`).
    pub gpus: Option<u32>,
    /// The partition (`--partition`).
    pub partition: Option<String>,
    /// Further `sbatch` flags, passed as they are.
    #[serde(default)]
    pub sbatch: Vec<String>,
}
