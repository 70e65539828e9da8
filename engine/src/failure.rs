//! What the last failed run of a stage said, kept so that `status` and `report` can tell a
//! stage that failed from one that never ran.
//!
//! A failure writes a small JSON object to the cache (the key it ran under, the error chain,
//! when) and points the ref `<pipeline>/<stage>#failed` at it (`#` cannot occur in stage or
//! pipeline names, so it never collides with the last-run ref). A later successful run of the
//! same key makes the record moot: the stage is then fresh, and readers only consider a record
//! whose key is the stage's current one. `gc` removes these refs and objects (no entry names
//! them), so a collected cache forgets failures; the next failing run records it again.

use cache::{CacheError, Digest, Store};
use serde::{Deserialize, Serialize};

use crate::plan::Plan;

/// The record of one failed run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Failure {
    /// The key the stage ran under.
    pub key: Digest,
    /// The error chain, outermost first.
    pub error: Vec<String>,
    /// When it failed, in seconds since the Unix epoch.
    pub finished_unix: u64,
    /// How long the failed attempt ran.
    pub seconds: f64,
}

/// The ref naming the failure record of `stage`.
pub fn ref_name(plan: &Plan<'_>, stage: usize) -> String {
    format!("{}/{}#failed", plan.name, plan.stages[stage].name)
}

/// Records that `stage` failed under `failure.key`.
pub fn record(
    store: &dyn Store,
    plan: &Plan<'_>,
    stage: usize,
    failure: &Failure,
) -> Result<(), CacheError> {
    // Serializing a struct of strings and numbers cannot fail (NaN becomes null).
    let bytes = serde_json::to_vec(failure).unwrap_or_default();
    let digest = store.put_object(&bytes)?;
    store.put_ref(&ref_name(plan, stage), &digest)
}

/// The last failure recorded for `stage`, if any. A record that is gone or damaged reads as
/// none (it is only a note).
pub fn last(
    store: &dyn Store,
    plan: &Plan<'_>,
    stage: usize,
) -> Result<Option<Failure>, CacheError> {
    let Some(digest) = store.get_ref(&ref_name(plan, stage))? else { return Ok(None) };
    match store.get_object(&digest) {
        Ok(bytes) => Ok(serde_json::from_slice(&bytes).ok()),
        Err(CacheError::MissingObject { .. } | CacheError::Corrupt { .. }) => Ok(None),
        Err(e) => Err(e),
    }
}

/// The last failure of `stage` when it happened under `key` (the stage's current key).
pub fn of_key(
    store: &dyn Store,
    plan: &Plan<'_>,
    stage: usize,
    key: &Digest,
) -> Result<Option<Failure>, CacheError> {
    Ok(last(store, plan, stage)?.filter(|f| &f.key == key))
}
