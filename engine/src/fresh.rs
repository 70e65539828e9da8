//! Freshness: whether each stage's current key has a complete cache entry, and if not, why,
//! said with old and new values ("with.iterations 500 → 800", "input data changed",
//! "kind version 2 → 3", "never run").
//!
//! The reasons come from comparing the stage's current key document with the one of its last
//! run, found through the ref `<pipeline>/<stage>` that every run points at the key it used.
//! A stage whose input comes from a stale stage cannot know its key yet (the input's bytes are
//! not computed); it is stale with the reason "input data comes from gan, which will re-run",
//! so staleness is reported transitively. It may still turn out cached when the upstream
//! re-run writes identical bytes (early cutoff).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;

use cache::{Cache, CacheError, Digest};
use serde_json::Value;

use crate::key::{KeyDocument, KEY_FORMAT};
use crate::plan::{show_input_name, Plan, PlannedStage};

/// Why a stage will run.
#[derive(Clone, Debug, PartialEq)]
pub enum Reason {
    NeverRun,
    Forced,
    /// The current key was used before, but its entry or an output object is gone.
    ResultMissing,
    /// The last run's entry is gone (removed by gc), so what changed cannot be said.
    LastRunUnknown,
    Format {
        old: u32,
        new: u32,
    },
    Kind {
        old: String,
        new: String,
    },
    KindVersion {
        old: u32,
        new: u32,
    },
    /// `path` is dotted inside `with`; `None` means absent.
    Param {
        path: String,
        old: Option<Value>,
        new: Option<Value>,
    },
    Seed {
        old: u64,
        new: u64,
    },
    InputChanged {
        port: String,
    },
    InputAdded {
        port: String,
    },
    InputRemoved {
        port: String,
    },
    /// What the stage reads from outside the cache (its files) changed.
    External,
    /// The input's producer is stale itself.
    Upstream {
        port: String,
        stage: String,
    },
}

fn show(v: &Option<Value>) -> String {
    match v {
        None => "(unset)".to_string(),
        Some(Value::String(s)) => s.clone(),
        Some(v) => v.to_string(),
    }
}

impl fmt::Display for Reason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reason::NeverRun => write!(f, "never run"),
            Reason::Forced => write!(f, "forced"),
            Reason::ResultMissing => write!(f, "cached result missing"),
            Reason::LastRunUnknown => {
                write!(f, "changed since the last run (whose record is gone)")
            }
            Reason::Format { old, new } => write!(f, "key format {old} → {new}"),
            Reason::Kind { old, new } => write!(f, "kind {old} → {new}"),
            Reason::KindVersion { old, new } => write!(f, "kind version {old} → {new}"),
            Reason::Param { path, old, new } => {
                write!(f, "with.{path} {} → {}", show(old), show(new))
            }
            Reason::Seed { old, new } => write!(f, "seed {old} → {new}"),
            Reason::External => write!(f, "files read from outside the cache changed"),
            Reason::InputChanged { port } => write!(f, "input {} changed", show_input_name(port)),
            Reason::InputAdded { port } => write!(f, "input {} added", show_input_name(port)),
            Reason::InputRemoved { port } => write!(f, "input {} removed", show_input_name(port)),
            Reason::Upstream { port, stage } => {
                write!(f, "input {} comes from {stage}, which will re-run", show_input_name(port))
            }
        }
    }
}

/// What changed from `old` to `new`. `upstream` names the inputs whose producers are stale
/// (port → producing stage); their digests in `new` are placeholders.
pub fn diff(
    old: &KeyDocument,
    new: &KeyDocument,
    upstream: &BTreeMap<String, String>,
) -> Vec<Reason> {
    let mut out = Vec::new();
    if old.format != new.format {
        out.push(Reason::Format { old: old.format, new: new.format });
    }
    if old.kind != new.kind {
        out.push(Reason::Kind { old: old.kind.clone(), new: new.kind.clone() });
    }
    if old.kind_version != new.kind_version {
        out.push(Reason::KindVersion { old: old.kind_version, new: new.kind_version });
    }
    diff_values("", Some(&old.params), Some(&new.params), &mut out);
    if old.seed != new.seed {
        out.push(Reason::Seed { old: old.seed, new: new.seed });
    }
    if old.external != new.external {
        out.push(Reason::External);
    }
    let ports: BTreeSet<&String> = old.inputs.keys().chain(new.inputs.keys()).collect();
    for port in ports {
        match (old.inputs.get(port), new.inputs.get(port)) {
            (_, Some(_)) if upstream.contains_key(port) => {
                out.push(Reason::Upstream { port: port.clone(), stage: upstream[port].clone() })
            }
            (Some(a), Some(b)) if a != b => out.push(Reason::InputChanged { port: port.clone() }),
            (None, Some(_)) => out.push(Reason::InputAdded { port: port.clone() }),
            (Some(_), None) => out.push(Reason::InputRemoved { port: port.clone() }),
            _ => {}
        }
    }
    out
}

fn diff_values(path: &str, old: Option<&Value>, new: Option<&Value>, out: &mut Vec<Reason>) {
    match (old, new) {
        (Some(Value::Object(a)), Some(Value::Object(b))) => {
            let keys: BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                let p = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                diff_values(&p, a.get(k), b.get(k), out);
            }
        }
        (a, b) if a != b => {
            out.push(Reason::Param { path: path.to_string(), old: a.cloned(), new: b.cloned() })
        }
        _ => {}
    }
}

/// The key document of `stage` with the given input digests.
pub fn key_document(stage: &PlannedStage<'_>, inputs: BTreeMap<String, String>) -> KeyDocument {
    KeyDocument {
        format: KEY_FORMAT,
        kind: stage.kind.kind().to_string(),
        kind_version: stage.kind.version(),
        params: stage.params.clone(),
        inputs,
        seed: stage.seed,
        external: stage.external.clone(),
    }
}

/// The ref that points at the key of a stage's last run.
pub fn ref_name(plan: &Plan<'_>, stage: usize) -> String {
    format!("{}/{}", plan.name, plan.stages[stage].name)
}

/// One stage's freshness.
#[derive(Clone, Debug)]
pub struct StageState {
    /// The current key, when every input is fresh.
    pub key: Option<Digest>,
    pub fresh: bool,
    /// Empty when fresh.
    pub reasons: Vec<Reason>,
    /// The cached outputs, when fresh.
    pub outputs: Option<BTreeMap<String, Digest>>,
}

/// The freshness of every stage of `plan` (in plan order) against `cache` (`None`: no cache
/// yet). `forced` stages count as stale.
pub fn assess(
    plan: &Plan<'_>,
    cache: Option<&Cache>,
    forced: &BTreeSet<usize>,
) -> Result<Vec<StageState>, CacheError> {
    let mut states: Vec<StageState> = Vec::with_capacity(plan.stages.len());
    for (i, stage) in plan.stages.iter().enumerate() {
        let mut inputs = BTreeMap::new();
        let mut upstream = BTreeMap::new();
        for slot in plan.input_slots(i) {
            let src = slot.source;
            match states[src.stage].outputs.as_ref().and_then(|o| o.get(&src.port)) {
                Some(d) => {
                    inputs.insert(slot.key, d.to_string());
                }
                None => {
                    inputs.insert(slot.key.clone(), String::new());
                    upstream.insert(slot.key, plan.stages[src.stage].name.clone());
                }
            }
        }
        let doc = key_document(stage, inputs);
        let key = upstream.is_empty().then(|| doc.key());
        let mut outputs = None;
        if let (Some(key), Some(cache)) = (key, cache) {
            if let Some(entry) = cache.get_entry(&key)? {
                if cache.has_outputs(&entry) {
                    outputs = Some(entry.outputs);
                }
            }
        }
        let forced_here = forced.contains(&i);
        if outputs.is_some() && !forced_here {
            states.push(StageState { key, fresh: true, reasons: Vec::new(), outputs });
            continue;
        }
        let mut reasons = Vec::new();
        if forced_here {
            reasons.push(Reason::Forced);
        }
        let last = match cache {
            Some(c) => c.get_ref(&ref_name(plan, i))?,
            None => None,
        };
        match last {
            None => reasons.push(Reason::NeverRun),
            Some(last) if Some(last) == key => {
                if outputs.is_none() {
                    reasons.push(Reason::ResultMissing);
                }
            }
            Some(last) => {
                let old = match cache {
                    Some(c) => {
                        c.get_entry(&last)?.and_then(|e| KeyDocument::from_value(&e.key_document))
                    }
                    None => None,
                };
                match old {
                    Some(old) => {
                        let changes = diff(&old, &doc, &upstream);
                        if changes.is_empty() {
                            reasons.push(Reason::LastRunUnknown);
                        }
                        reasons.extend(changes);
                    }
                    None => reasons.push(Reason::LastRunUnknown),
                }
            }
        }
        // A forced stage keeps its outputs for its dependents' keys only if it ends up with
        // the same bytes, which is not known yet.
        let outputs = if forced_here { None } else { outputs };
        states.push(StageState { key, fresh: false, reasons, outputs });
    }
    Ok(states)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn doc(params: Value, data: &str) -> KeyDocument {
        KeyDocument {
            format: KEY_FORMAT,
            kind: "pg_finetune".into(),
            kind_version: 2,
            params,
            inputs: BTreeMap::from([("data".to_string(), data.to_string())]),
            seed: 7,
            external: None,
        }
    }

    fn check(old: &KeyDocument, new: &KeyDocument, expected: &[&str]) {
        let got: Vec<String> =
            diff(old, new, &BTreeMap::new()).iter().map(|r| r.to_string()).collect();
        assert_eq!(got, expected);
    }

    #[test]
    fn reasons_name_old_and_new_values() {
        let a = doc(json!({"iterations": 500, "quality": {"kind": "grasp"}}), "aa");
        check(&a, &a, &[]);
        check(
            &a,
            &doc(json!({"iterations": 800, "quality": {"kind": "grasp"}}), "aa"),
            &["with.iterations 500 → 800"],
        );
        check(
            &a,
            &doc(json!({"iterations": 500, "quality": {"kind": "components"}}), "aa"),
            &["with.quality.kind grasp → components"],
        );
        check(
            &a,
            &doc(json!({"iterations": 500, "quality": {"kind": "grasp"}}), "bb"),
            &["input data changed"],
        );
        let mut v = a.clone();
        v.kind_version = 3;
        v.seed = 8;
        check(&a, &v, &["kind version 2 → 3", "seed 7 → 8"]);
    }

    #[test]
    fn stale_producers_are_named() {
        let a = doc(json!({}), "aa");
        let b = doc(json!({}), "");
        let up = BTreeMap::from([("data".to_string(), "gan".to_string())]);
        let got: Vec<String> = diff(&a, &b, &up).iter().map(|r| r.to_string()).collect();
        assert_eq!(got, ["input data comes from gan, which will re-run"]);
    }
}
