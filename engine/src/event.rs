//! What a run reports as it goes: one [`Event`] per happening, in the order the coordinator
//! sees them. The binary prints them as JSON lines (`--json`) or as progress on the terminal.
//! Times (`at`, `started`, `finished`) are seconds since the run began.

use std::collections::BTreeMap;

use serde::Serialize;

/// How a stage ended in a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Ran,
    Cached,
    Failed,
    Skipped,
}

/// One event of a run.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// A stage started computing (cached stages do not start).
    Start { stage: String, kind: String, key: String, at: f64 },
    /// A stage reported progress in its own units.
    Progress { stage: String, done: u64, total: Option<u64> },
    /// A stage reported a status text.
    Message { stage: String, text: String },
    /// A stage ran or was found cached.
    Finish {
        stage: String,
        kind: String,
        status: Status,
        key: String,
        seconds: f64,
        started: f64,
        finished: f64,
        outputs: BTreeMap<String, String>,
    },
    /// A stage failed; `error` is the whole chain joined, `chain` its parts.
    Failed {
        stage: String,
        kind: String,
        key: String,
        error: String,
        chain: Vec<String>,
        started: f64,
        finished: f64,
    },
    /// A stage did not run because a stage it depends on failed.
    Skipped { stage: String, kind: String, because: String },
    /// A cached object was corrupt: it was removed and `stage` is recomputed.
    Corrupt { stage: String, digest: String, path: String },
    /// An `outputs:` file was written.
    Output { stage: String, port: String, path: String },
    /// An `outputs:` file could not be written.
    OutputFailed { stage: String, port: String, path: String, error: String },
    /// Always the last event.
    Summary { ok: bool, stages: Vec<SummaryStage> },
}

/// One stage in the summary.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SummaryStage {
    /// The instance name (`gan@seed=3`), or the stage's name when it is not expanded.
    pub name: String,
    pub kind: String,
    /// For an instance of an expanded stage: the stage's name as written.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub instance_of: Option<String>,
    /// For an instance: its axis values.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub axes: BTreeMap<String, serde_json::Value>,
    pub status: Status,
    pub key: Option<String>,
    pub seconds: f64,
    pub outputs: BTreeMap<String, String>,
}
