//! Stage-run keys: blake3 over a canonical JSON document.
//!
//! | hashed input | why |
//! |---|---|
//! | `format`: [`KEY_FORMAT`] | bumping it invalidates every key when this recipe changes |
//! | `kind`: the kind name | two kinds never share results |
//! | `kind_version`: [`Stage::version`](crate::Stage::version) | a kind bumps it when its outputs change for the same inputs |
//! | `params`: the resolved parameters | defaults applied by the kind, overrides included; so writing a default explicitly, key order, comments and formatting change nothing |
//! | `inputs`: port → digest of the input artifact's bytes | content, not names or times: an upstream re-run that writes identical bytes leaves this key unchanged (early cutoff) |
//! | `seed`: the stage's seed | the pipeline's `seed:` or the stage's own |
//! | `external`: [`Stage::fingerprint`](crate::Stage::fingerprint), when the kind has one | a digest of files read from outside the cache (`load_meshes`): the stage re-runs when they change; omitted from the document when absent, so other keys are unaffected |
//!
//! | excluded | why |
//! |---|---|
//! | the stage's name and the pipeline's name | renaming a stage does not change what it computes |
//! | timestamps, mtimes | a key depends on content only |
//! | absolute paths, the working directory | the same pipeline gives the same keys in any checkout |
//! | thread count (`--jobs`) | results never depend on it |
//! | host name, user | caches may be shared between machines |
//! | `outputs:` paths | where results are copied to does not change them |
//! | `resources:` (cpus, memory, time, GPUs, partition of a cluster job) | where and with what a stage runs does not change what it computes; the device a training stage computes on is a parameter |
//! | a kind's [`LOCATION_PARAMS`](crate::StageKind::LOCATION_PARAMS) (`load_meshes`'s `path`) | where data lives is not what it is: the fingerprint (`external`) holds the files' relative names and content digests, so moved data or another machine's copy keeps the key |
//!
//! Training stages that run on a device record the device and dtype among their parameters,
//! so those take part through `params`.
//!
//! The document is serialized with serde_json, whose maps are sorted (`BTreeMap`, no
//! `preserve_order`), with no whitespace: the same document always gives the same bytes.

use std::collections::BTreeMap;

use cache::Digest;
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// The version of the recipe in this module. Bump it whenever the document changes shape or
/// meaning (the golden-digest test fails until you do).
pub const KEY_FORMAT: u32 = 1;

/// What a stage run's key is computed from. Stored in the cache entry, so that the next run can
/// say what changed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KeyDocument {
    pub format: u32,
    pub kind: String,
    pub kind_version: u32,
    pub params: Value,
    /// Input port → digest (64 hex characters) of the artifact's bytes.
    pub inputs: BTreeMap<String, String>,
    pub seed: u64,
    /// A digest of what the stage reads from outside the cache, when it reads anything.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub external: Option<String>,
}

impl KeyDocument {
    /// The canonical JSON bytes that are hashed.
    pub fn canonical_bytes(&self) -> Vec<u8> {
        // Serializing a struct of strings, integers and JSON values cannot fail.
        serde_json::to_vec(self).unwrap_or_else(|e| {
            panic!("key document does not serialize ({e}): this is a bug in pipeline")
        })
    }

    /// The key: blake3 of the canonical bytes.
    pub fn key(&self) -> Digest {
        Digest(*blake3::hash(&self.canonical_bytes()).as_bytes())
    }

    /// As stored in the cache entry.
    pub fn to_value(&self) -> Value {
        serde_json::to_value(self).unwrap_or(Value::Null)
    }

    /// Read back from a cache entry; `None` when the entry was written with another format.
    pub fn from_value(v: &Value) -> Option<Self> {
        serde_json::from_value(v.clone()).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn fixture() -> KeyDocument {
        KeyDocument {
            format: KEY_FORMAT,
            kind: "train_gan".into(),
            kind_version: 2,
            params: json!({"iterations": 2000, "batch_size": 64, "optimizer": {"lr": 0.0002, "beta1": 0.5}}),
            inputs: BTreeMap::from([(
                "data".to_string(),
                "af1349b9f5f9a1a6a0404dea36dcc9499bcb25c9adc112b7cc9a93cae41f3262".to_string(),
            )]),
            seed: 7,
            external: None,
        }
    }

    /// Pins the recipe: if this fails, the key recipe changed; bump KEY_FORMAT and update it.
    #[test]
    fn golden_digest() {
        let doc = fixture();
        assert_eq!(
            String::from_utf8(doc.canonical_bytes()).unwrap(),
            r#"{"format":1,"kind":"train_gan","kind_version":2,"params":{"batch_size":64,"iterations":2000,"optimizer":{"beta1":0.5,"lr":0.0002}},"inputs":{"data":"af1349b9f5f9a1a6a0404dea36dcc9499bcb25c9adc112b7cc9a93cae41f3262"},"seed":7}"#
        );
        assert_eq!(doc.key().to_string(), GOLDEN);
    }

    /// blake3 of the canonical bytes above, computed independently with the Python `blake3` package.
    const GOLDEN: &str = "8ec4a70f633ac4c7f478d2a17a679d717da3f988f876214f45a833229a3fa582";

    #[test]
    fn params_are_canonical_whatever_the_insertion_order() {
        let a: Value = serde_json::from_str(r#"{"b": 1, "a": {"y": 2, "x": 3}}"#).unwrap();
        let b: Value = serde_json::from_str(r#"{"a": {"x": 3, "y": 2}, "b": 1}"#).unwrap();
        let mut da = fixture();
        da.params = a;
        let mut db = fixture();
        db.params = b;
        assert_eq!(da.key(), db.key());
        assert_ne!(da.key(), fixture().key());
    }

    #[test]
    fn round_trips_through_the_entry() {
        let doc = fixture();
        assert_eq!(KeyDocument::from_value(&doc.to_value()), Some(doc));
    }
}
