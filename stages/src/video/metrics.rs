//! The `metrics` artifact (`specs/video.md`, "Names"): PSNR and SSIM per predicted step, means
//! over the sequences, for every model and probe and for the identity baseline.
//!
//! | column | type | content |
//! |---|---|---|
//! | `model` | `utf8` | the model, or `identity` (the last observed frame repeated) |
//! | `probe` | `utf8` | the actions given (`true`, `reversed`, `double`; `true` for identity) |
//! | `split` | `utf8` | the split of the sequences |
//! | `step` | `uint16` | 1, 2, … |
//! | `psnr` | `float64` | mean PSNR (dB) over the sequences (`inf` if any prediction was exact) |
//! | `ssim` | `float64` | mean SSIM |
//! | `n` | `uint32` | how many predictions the means are over |
//!
//! Schema metadata `pixel_convention` and `ssim` say how the numbers were computed.

use std::collections::HashMap;
use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, StringArray, UInt16Array, UInt32Array};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use engine::{ArtifactType, Form};

pub const METRICS: ArtifactType = ArtifactType { name: "metrics", form: Form::Table, version: 1 };

/// The metadata of every metrics table.
pub const PIXEL_CONVENTION: &str = "images in [0, 1] (u8 / 255), data range 1: PSNR = 10·log10(1 / MSE) over all pixels and channels; a [-1, 1] convention gives a PSNR 6.02 dB lower";
pub const SSIM_CONVENTION: &str = "11x11 Gaussian window, sigma 1.5, K1 0.01, K2 0.03, population covariances, per channel then averaged; mean over pixels at least 5 from the border (scikit-image structural_similarity(gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1, channel_axis=-1))";

/// One row of a metrics table.
#[derive(Clone, Debug, PartialEq)]
pub struct MetricRow {
    pub model: String,
    pub probe: String,
    pub split: String,
    pub step: u16,
    pub psnr: f64,
    pub ssim: f64,
    pub n: u32,
}

pub fn schema() -> Schema {
    Schema::new(vec![
        Field::new("model", DataType::Utf8, false),
        Field::new("probe", DataType::Utf8, false),
        Field::new("split", DataType::Utf8, false),
        Field::new("step", DataType::UInt16, false),
        Field::new("psnr", DataType::Float64, false),
        Field::new("ssim", DataType::Float64, false),
        Field::new("n", DataType::UInt32, false),
    ])
    .with_metadata(HashMap::from([
        ("pixel_convention".to_string(), PIXEL_CONVENTION.to_string()),
        ("ssim".to_string(), SSIM_CONVENTION.to_string()),
    ]))
}

pub fn to_table(rows: &[MetricRow]) -> RecordBatch {
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| &r.model))),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| &r.probe))),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| &r.split))),
        Arc::new(UInt16Array::from_iter_values(rows.iter().map(|r| r.step))),
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.psnr))),
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.ssim))),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.n))),
    ];
    RecordBatch::try_new(Arc::new(schema()), columns)
        .expect("consistent columns: this is a bug in pipeline")
}
