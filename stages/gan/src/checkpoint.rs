//! Checkpoints as safetensors files (tensor names in the crate documentation). The safetensors
//! crate writes its metadata map in hash order, so the header is rewritten with sorted keys:
//! the same state always gives the same bytes.

use std::collections::{BTreeMap, HashMap};

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use crate::arch::Architecture;
use crate::{GanError, Result};

/// The value of the `format` metadata key.
pub const FORMAT: &str = "pipeline-gan/1";

/// A training state in host memory.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    pub architecture: Architecture,
    /// Training iterations done.
    pub iteration: u64,
    /// The seed of the run that wrote it (informative; a resumed run uses its own seed).
    pub seed: u64,
    /// Adam updates done by the generator's and the discriminator's optimizer.
    pub generator_steps: u64,
    pub discriminator_steps: u64,
    /// Every tensor by name: shape and f32 values.
    pub tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

fn bad(message: impl Into<String>) -> GanError {
    GanError::Checkpoint(message.into())
}

impl Checkpoint {
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(k, (shape, v))| {
                (k.clone(), shape.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect())
            })
            .collect();
        let views = bytes
            .iter()
            .map(|(k, shape, b)| {
                TensorView::new(Dtype::F32, shape.clone(), b)
                    .map(|v| (k.clone(), v))
                    .map_err(|e| bad(format!("tensor `{k}`: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        let arch = serde_json::to_string(&self.architecture).map_err(|e| bad(e.to_string()))?;
        let meta: HashMap<String, String> = [
            ("format".to_string(), FORMAT.to_string()),
            ("architecture".to_string(), arch),
            ("iteration".to_string(), self.iteration.to_string()),
            ("seed".to_string(), self.seed.to_string()),
            ("adam.generator.step".to_string(), self.generator_steps.to_string()),
            ("adam.discriminator.step".to_string(), self.discriminator_steps.to_string()),
        ]
        .into_iter()
        .collect();
        let raw = safetensors::serialize(views, Some(meta)).map_err(|e| bad(e.to_string()))?;
        canonical_header(&raw)
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| bad(e.to_string()))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let get =
            |k: &str| meta.get(k).ok_or_else(|| bad(format!("metadata key `{k}` is missing")));
        if get("format")? != FORMAT {
            return Err(bad(format!("format `{}` is not `{FORMAT}`", get("format")?)));
        }
        let architecture: Architecture = serde_json::from_str(get("architecture")?)
            .map_err(|e| bad(format!("architecture: {e}")))?;
        let num = |k: &str| -> Result<u64> {
            get(k)?.parse().map_err(|e| bad(format!("metadata `{k}`: {e}")))
        };
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            if view.dtype() != Dtype::F32 {
                return Err(bad(format!("tensor `{name}` is {:?}, not F32", view.dtype())));
            }
            let values = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            tensors.insert(name, (view.shape().to_vec(), values));
        }
        Ok(Self {
            architecture,
            iteration: num("iteration")?,
            seed: num("seed")?,
            generator_steps: num("adam.generator.step")?,
            discriminator_steps: num("adam.discriminator.step")?,
            tensors,
        })
    }
}

/// Rewrite the JSON header of a safetensors buffer with sorted keys (padding to 8 bytes).
fn canonical_header(raw: &[u8]) -> Result<Vec<u8>> {
    let n = u64::from_le_bytes(raw[..8].try_into().map_err(|_| bad("short buffer"))?) as usize;
    let header: BTreeMap<String, serde_json::Value> =
        serde_json::from_slice(&raw[8..8 + n]).map_err(|e| bad(e.to_string()))?;
    let header: BTreeMap<String, serde_json::Value> = header
        .into_iter()
        .map(|(k, v)| {
            let v = match v {
                serde_json::Value::Object(m) => {
                    let sorted: BTreeMap<String, serde_json::Value> = m.into_iter().collect();
                    serde_json::to_value(sorted).unwrap_or_default()
                }
                other => other,
            };
            (k, v)
        })
        .collect();
    let mut text = serde_json::to_vec(&header).map_err(|e| bad(e.to_string()))?;
    text.resize(text.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + text.len() + raw.len() - 8 - n);
    out.extend((text.len() as u64).to_le_bytes());
    out.extend(text);
    out.extend(&raw[8 + n..]);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_exact_and_bytes_are_stable() {
        let mut tensors = BTreeMap::new();
        tensors.insert("b".to_string(), (vec![2, 2], vec![1.0, -2.5, 3.25, f32::MIN_POSITIVE]));
        tensors.insert("a".to_string(), (vec![3], vec![0.1, 0.2, 0.3]));
        let c = Checkpoint {
            architecture: Architecture::paper(),
            iteration: 7,
            seed: 3,
            generator_steps: 7,
            discriminator_steps: 5,
            tensors,
        };
        let bytes = c.to_bytes().unwrap();
        assert_eq!(Checkpoint::from_bytes(&bytes).unwrap(), c);
        for _ in 0..4 {
            assert_eq!(c.to_bytes().unwrap(), bytes);
        }
        assert!(Checkpoint::from_bytes(b"garbage!").is_err());
    }
}
