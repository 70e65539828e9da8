//! The `predictions` artifact (`specs/video.md`, "Names"): predicted frames, one row each,
//! written by `predict_video` and read by `video_metrics`.
//!
//! | column | type | content |
//! |---|---|---|
//! | `model` | `utf8` | the model's name (`single_dna`, `multi_cdna`, …) |
//! | `probe` | `utf8` | the actions it was given: `true`, `reversed` or `double` |
//! | `seq_id` | `uint32` | the sequence |
//! | `context_t` | `uint16` | the last observed frame |
//! | `t` | `uint16` | the frame predicted |
//! | `step` | `uint16` | 1, 2, … (the prediction's distance from the context, in predictions) |
//! | `image` | `fixed_size_binary(n·n·3)` | RGB, 8 bits, row-major HWC, as the `frames` images |
//!
//! The matching truth is the `frames` row `(seq_id, t)`; the identity prediction is the row
//! `(seq_id, context_t)`.

use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, AsArray, FixedSizeBinaryArray, StringArray, UInt16Array, UInt32Array,
};
use arrow::datatypes::{DataType, Field, Schema, UInt16Type, UInt32Type};
use arrow::record_batch::RecordBatch;
use engine::{ArtifactType, Form};

pub const PREDICTIONS: ArtifactType =
    ArtifactType { name: "predictions", form: Form::Table, version: 1 };

/// One predicted frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    pub model: String,
    pub probe: String,
    pub seq_id: u32,
    pub context_t: u16,
    pub t: u16,
    pub step: u16,
    pub image: Vec<u8>,
}

/// Why a table is not a valid predictions artifact.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PredictionsError {
    #[error("missing column `{0}`")]
    MissingColumn(&'static str),
    #[error("column `{column}` has type {found}, expected {expected}")]
    WrongType { column: &'static str, found: String, expected: &'static str },
    #[error("row {0}: null value")]
    Null(usize),
    #[error("images of {0} bytes are not n·n·3 for any n")]
    ImageSize(usize),
}

/// The schema of a predictions table with `n×n` images.
pub fn schema(n: usize) -> Schema {
    Schema::new(vec![
        Field::new("model", DataType::Utf8, false),
        Field::new("probe", DataType::Utf8, false),
        Field::new("seq_id", DataType::UInt32, false),
        Field::new("context_t", DataType::UInt16, false),
        Field::new("t", DataType::UInt16, false),
        Field::new("step", DataType::UInt16, false),
        Field::new("image", DataType::FixedSizeBinary((n * n * 3) as i32), false),
    ])
}

/// A predictions table of `n×n` images.
///
/// # Panics
/// When an image does not hold `n·n·3` bytes (a bug in the caller).
pub fn to_table(n: usize, rows: &[Prediction]) -> RecordBatch {
    let mut images = Vec::with_capacity(rows.len() * n * n * 3);
    for r in rows {
        assert_eq!(r.image.len(), n * n * 3, "image size: this is a bug in pipeline");
        images.extend_from_slice(&r.image);
    }
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| &r.model))),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| &r.probe))),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.seq_id))),
        Arc::new(UInt16Array::from_iter_values(rows.iter().map(|r| r.context_t))),
        Arc::new(UInt16Array::from_iter_values(rows.iter().map(|r| r.t))),
        Arc::new(UInt16Array::from_iter_values(rows.iter().map(|r| r.step))),
        Arc::new(
            FixedSizeBinaryArray::try_new((n * n * 3) as i32, images.into(), None)
                .expect("fixed-size images: this is a bug in pipeline"),
        ),
    ];
    RecordBatch::try_new(Arc::new(schema(n)), columns)
        .expect("consistent columns: this is a bug in pipeline")
}

/// A predictions table as read: typed views of its columns.
pub struct PredictionsView<'a> {
    /// The image side.
    pub resolution: usize,
    pub model: &'a StringArray,
    pub probe: &'a StringArray,
    pub seq_id: &'a UInt32Array,
    pub context_t: &'a UInt16Array,
    pub t: &'a UInt16Array,
    pub step: &'a UInt16Array,
    pub image: &'a FixedSizeBinaryArray,
}

impl<'a> PredictionsView<'a> {
    /// Reads and checks a predictions table (column types, square RGB images, no nulls).
    pub fn new(batch: &'a RecordBatch) -> Result<Self, PredictionsError> {
        let col = |name: &'static str| {
            batch.column_by_name(name).ok_or(PredictionsError::MissingColumn(name))
        };
        let wrong = |column: &'static str, c: &ArrayRef, expected: &'static str| {
            PredictionsError::WrongType { column, found: c.data_type().to_string(), expected }
        };
        let string = |name: &'static str| -> Result<&'a StringArray, PredictionsError> {
            let c = col(name)?;
            c.as_string_opt::<i32>().ok_or_else(|| wrong(name, c, "Utf8"))
        };
        let u16s = |name: &'static str| -> Result<&'a UInt16Array, PredictionsError> {
            let c = col(name)?;
            c.as_primitive_opt::<UInt16Type>().ok_or_else(|| wrong(name, c, "UInt16"))
        };
        let c = col("seq_id")?;
        let seq_id =
            c.as_primitive_opt::<UInt32Type>().ok_or_else(|| wrong("seq_id", c, "UInt32"))?;
        let c = col("image")?;
        let image = c
            .as_fixed_size_binary_opt()
            .ok_or_else(|| wrong("image", c, "FixedSizeBinary(n·n·3)"))?;
        let bytes = image.value_length() as usize;
        let n = ((bytes / 3) as f64).sqrt().round() as usize;
        if n * n * 3 != bytes || n == 0 {
            return Err(PredictionsError::ImageSize(bytes));
        }
        let view = Self {
            resolution: n,
            model: string("model")?,
            probe: string("probe")?,
            seq_id,
            context_t: u16s("context_t")?,
            t: u16s("t")?,
            step: u16s("step")?,
            image,
        };
        let columns: [&dyn Array; 7] =
            [view.model, view.probe, view.seq_id, view.context_t, view.t, view.step, view.image];
        for row in 0..batch.num_rows() {
            if columns.iter().any(|c| c.is_null(row)) {
                return Err(PredictionsError::Null(row));
            }
        }
        Ok(view)
    }

    pub fn len(&self) -> usize {
        self.seq_id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
