//! Checkpoints as safetensors files: named f32 tensors and string metadata. The safetensors
//! crate writes its metadata map in hash order, so the header is rewritten with sorted keys:
//! the same state always gives the same bytes. A model's checkpoint type (for example
//! `gan::Checkpoint`) decides the tensor names and metadata keys and builds on
//! [`to_bytes`]/[`from_bytes`]; [`put`] and [`take`] move tensors in and out of the map.

use std::collections::{BTreeMap, HashMap};

use candle_core::{Device, Tensor};
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use crate::{Error, Result};

/// Tensors by name: shape and f32 values (row-major).
pub type Tensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Metadata by key.
pub type Metadata = BTreeMap<String, String>;

fn bad(message: impl Into<String>) -> Error {
    Error::Checkpoint(message.into())
}

/// The safetensors bytes of `tensors` and `metadata`, with a sorted header.
pub fn to_bytes(tensors: &Tensors, metadata: &Metadata) -> Result<Vec<u8>> {
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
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
    let meta: HashMap<String, String> =
        metadata.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    let raw = safetensors::serialize(views, Some(meta)).map_err(|e| bad(e.to_string()))?;
    canonical_header(&raw)
}

/// The tensors and metadata of safetensors `bytes`; every tensor must be F32.
pub fn from_bytes(bytes: &[u8]) -> Result<(Tensors, Metadata)> {
    let st =
        SafeTensors::deserialize(bytes).map_err(|e| bad(format!("not a safetensors file: {e}")))?;
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| bad(e.to_string()))?;
    let meta: Metadata = header.metadata().clone().unwrap_or_default().into_iter().collect();
    let mut tensors = Tensors::new();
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
    Ok((tensors, meta))
}

/// The metadata value of `key`, or an error naming it.
pub fn meta<'a>(metadata: &'a Metadata, key: &str) -> Result<&'a str> {
    metadata
        .get(key)
        .map(String::as_str)
        .ok_or_else(|| bad(format!("metadata key `{key}` is missing")))
}

/// The metadata value of `key` as a number.
pub fn meta_u64(metadata: &Metadata, key: &str) -> Result<u64> {
    meta(metadata, key)?.parse().map_err(|e| bad(format!("metadata `{key}`: {e}")))
}

/// What every training checkpoint's metadata records beside its model's own keys: the
/// iterations done, the seed of the run that wrote it and the updates of both optimizers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Progress {
    pub iteration: u64,
    pub seed: u64,
    pub generator_steps: u64,
    pub discriminator_steps: u64,
}

/// A training checkpoint's bytes: `tensors` with the metadata `format`, `architecture` (JSON
/// text), `iteration`, `seed`, `adam.generator.step`, `adam.discriminator.step` and `extra`.
pub fn write_training(
    tensors: &Tensors,
    format: &str,
    architecture: String,
    progress: &Progress,
    extra: &[(&str, String)],
) -> Result<Vec<u8>> {
    let mut meta: Metadata = [
        ("format", format.to_string()),
        ("architecture", architecture),
        ("iteration", progress.iteration.to_string()),
        ("seed", progress.seed.to_string()),
        ("adam.generator.step", progress.generator_steps.to_string()),
        ("adam.discriminator.step", progress.discriminator_steps.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    meta.extend(extra.iter().map(|(k, v)| (k.to_string(), v.clone())));
    to_bytes(tensors, &meta)
}

/// The tensors, metadata and progress of [`write_training`]'s bytes, which must be of
/// `format` (`what` ends the error otherwise, e.g. " (not a video model's checkpoint)").
pub fn read_training(
    bytes: &[u8],
    format: &str,
    what: &str,
) -> Result<(Tensors, Metadata, Progress)> {
    let (tensors, metadata) = from_bytes(bytes)?;
    let found = meta(&metadata, "format")?;
    if found != format {
        return Err(bad(format!("format `{found}` is not `{format}`{what}")));
    }
    let progress = Progress {
        iteration: meta_u64(&metadata, "iteration")?,
        seed: meta_u64(&metadata, "seed")?,
        generator_steps: meta_u64(&metadata, "adam.generator.step")?,
        discriminator_steps: meta_u64(&metadata, "adam.discriminator.step")?,
    };
    Ok((tensors, metadata, progress))
}

/// Adds `t` (f32, any device) under `name`.
pub fn put(tensors: &mut Tensors, name: impl Into<String>, t: &Tensor) -> Result<()> {
    let values = t.flatten_all()?.to_vec1::<f32>()?;
    tensors.insert(name.into(), (t.dims().to_vec(), values));
    Ok(())
}

/// The tensor `name` on `device`, which must have the shape `want` (`what` names what needs
/// it in the error, for example "the architecture").
pub fn take(
    tensors: &Tensors,
    name: &str,
    want: &[usize],
    device: &Device,
    what: &str,
) -> Result<Tensor> {
    let (shape, values) =
        tensors.get(name).ok_or_else(|| bad(format!("tensor `{name}` is missing")))?;
    if shape != want {
        return Err(bad(format!("tensor `{name}` has shape {shape:?} but {what} needs {want:?}")));
    }
    Ok(Tensor::from_vec(values.clone(), shape.as_slice(), device)?)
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
        let mut tensors = Tensors::new();
        tensors.insert("b".to_string(), (vec![2, 2], vec![1.0, -2.5, 3.25, f32::MIN_POSITIVE]));
        tensors.insert("a".to_string(), (vec![3], vec![0.1, 0.2, 0.3]));
        let metadata: Metadata = [("z", "last"), ("format", "test/1"), ("m", "{\"x\":1}")]
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .into();
        let bytes = to_bytes(&tensors, &metadata).unwrap();
        assert_eq!(from_bytes(&bytes).unwrap(), (tensors.clone(), metadata.clone()));
        for _ in 0..4 {
            assert_eq!(to_bytes(&tensors, &metadata).unwrap(), bytes);
        }
        assert!(from_bytes(b"garbage!").is_err());
        let (_, m) = from_bytes(&bytes).unwrap();
        assert_eq!(
            meta_u64(&m, "z").unwrap_err().to_string().split(':').next(),
            Some("metadata `z`")
        );
        assert_eq!(meta(&m, "q").unwrap_err().to_string(), "metadata key `q` is missing");
    }

    #[test]
    fn take_checks_presence_and_shape() {
        let dev = Device::Cpu;
        let mut tensors = Tensors::new();
        put(&mut tensors, "w", &Tensor::new(&[[1.0f32, 2.0], [3.0, 4.0]], &dev).unwrap()).unwrap();
        let t = take(&tensors, "w", &[2, 2], &dev, "the model").unwrap();
        assert_eq!(t.to_vec2::<f32>().unwrap(), [[1.0, 2.0], [3.0, 4.0]]);
        let e = take(&tensors, "w", &[4], &dev, "the model").unwrap_err().to_string();
        assert_eq!(e, "tensor `w` has shape [2, 2] but the model needs [4]");
        let e = take(&tensors, "v", &[4], &dev, "the model").unwrap_err().to_string();
        assert_eq!(e, "tensor `v` is missing");
    }
}
