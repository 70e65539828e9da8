//! Run entries: what one stage run under one key produced.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::Digest;

/// The record of one finished stage run, stored under its key.
///
/// The cache does not interpret the key document; the engine keeps it so that the next `status`
/// can say what changed between two keys.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    /// The canonical document whose hash is the key.
    pub key_document: serde_json::Value,
    /// The output objects, by port name.
    pub outputs: BTreeMap<String, Digest>,
    /// How long the run took.
    pub seconds: f64,
    /// When it finished, in seconds since the Unix epoch.
    pub finished_unix: u64,
    /// Versions of the software that produced it (for example `pipeline` → `0.1.0`).
    pub versions: BTreeMap<String, String>,
}
