//! The `frames` artifact (`specs/video.md`, "Data"): one row per frame of the pushing videos.
//!
//! | column | type | content |
//! |---|---|---|
//! | `seq_id` | `uint32` | sequence id |
//! | `t` | `uint16` | frame index in the sequence (10 frames a second) |
//! | `split` | `utf8` | `train`, `test_seen` or `test_novel` (dictionary pages on disk) |
//! | `image` | `fixed_size_binary(n·n·3)` | RGB, 8 bits, row-major HWC (pixel convention in the metadata) |
//! | `state` | `fixed_size_list<float32, 5>` | end-effector x, y, z (m), pitch, yaw (rad) |
//! | `action` | `fixed_size_list<float32, 5>` | the pose commanded for frame `t + 1`, in the state's space |
//! | `objects` | `list<struct<id: uint16, x: float32, y: float32, theta: float32>>` | ground-truth object poses (m, rad) |
//!
//! Schema metadata: `resolution` (n), `pixel_convention`, `frame` (the table frame), `simulator`
//! (name, version, physics), `fps`, `state`, `split`, `families` and `palette` (of the split).
//! Rows are ordered by `seq_id`, then `t`.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, AsArray, FixedSizeBinaryArray, FixedSizeListArray, Float32Array, ListArray,
    StringArray, StructArray, UInt16Array, UInt32Array,
};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{DataType, Field, Fields, Float32Type, Schema, UInt16Type, UInt32Type};
use arrow::record_batch::RecordBatch;
use engine::{ArtifactType, Form};
use video::sim::Frame;

pub const FRAMES: ArtifactType = ArtifactType { name: "frames", form: Form::Table, version: 1 };

/// The schema metadata key holding the image side `n`.
pub const RESOLUTION_KEY: &str = "resolution";

/// Why a table is not a valid frames artifact.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FramesError {
    #[error("missing column `{0}`")]
    MissingColumn(&'static str),
    #[error("column `{column}` has type {found}, expected {expected}")]
    WrongType { column: &'static str, found: String, expected: String },
    #[error("schema metadata `resolution`: {0}")]
    Resolution(String),
    #[error("row {0}: null value")]
    Null(usize),
    #[error("frame (seq_id {0}, t {1}) appears twice")]
    Duplicate(u32, u16),
}

fn vec5_type() -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new_list_field(DataType::Float32, false)), 5)
}

fn object_fields() -> Fields {
    Fields::from(vec![
        Field::new("id", DataType::UInt16, false),
        Field::new("x", DataType::Float32, false),
        Field::new("y", DataType::Float32, false),
        Field::new("theta", DataType::Float32, false),
    ])
}

/// Plain strings: the engine reads dictionary-encoded columns as their values, and the Parquet
/// writer stores a one-value column as one dictionary page anyway.
fn split_type() -> DataType {
    DataType::Utf8
}

/// The schema of a frames table with `n×n` images and the given metadata.
pub fn schema(n: usize, metadata: HashMap<String, String>) -> Schema {
    let objects =
        DataType::List(Arc::new(Field::new_list_field(DataType::Struct(object_fields()), false)));
    Schema::new(vec![
        Field::new("seq_id", DataType::UInt32, false),
        Field::new("t", DataType::UInt16, false),
        Field::new("split", split_type(), false),
        Field::new("image", DataType::FixedSizeBinary((n * n * 3) as i32), false),
        Field::new("state", vec5_type(), false),
        Field::new("action", vec5_type(), false),
        Field::new("objects", objects, false),
    ])
    .with_metadata(metadata)
}

fn vec5_column(values: Vec<f32>) -> ArrayRef {
    let field = Arc::new(Field::new_list_field(DataType::Float32, false));
    Arc::new(
        FixedSizeListArray::try_new(field, 5, Arc::new(Float32Array::from(values)), None)
            .expect("five values a row: this is a bug in pipeline"),
    )
}

/// A frames table of `n×n` images from sequences `(seq_id, frames)` of one split, with
/// `metadata` (the resolution is added).
///
/// # Panics
/// When an image does not hold `n·n·3` bytes (a bug in the caller).
pub fn to_table(
    n: usize,
    split: &str,
    sequences: &[(u32, Vec<Frame>)],
    mut metadata: BTreeMap<String, String>,
) -> RecordBatch {
    metadata.insert(RESOLUTION_KEY.to_string(), n.to_string());
    let rows: usize = sequences.iter().map(|(_, f)| f.len()).sum();
    let (mut seq, mut t) = (Vec::with_capacity(rows), Vec::with_capacity(rows));
    let mut images = Vec::with_capacity(rows * n * n * 3);
    let (mut state, mut action) = (Vec::with_capacity(rows * 5), Vec::with_capacity(rows * 5));
    let mut offsets = vec![0i32];
    let (mut ids, mut xs, mut ys, mut thetas) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (id, frames) in sequences {
        for (k, f) in frames.iter().enumerate() {
            assert_eq!(f.image.len(), n * n * 3, "image size: this is a bug in pipeline");
            seq.push(*id);
            t.push(k as u16);
            images.extend_from_slice(&f.image);
            state.extend_from_slice(&f.state);
            action.extend_from_slice(&f.action);
            for o in &f.objects {
                ids.push(o.id);
                xs.push(o.x);
                ys.push(o.y);
                thetas.push(o.theta);
            }
            offsets.push(ids.len() as i32);
        }
    }
    let split_col = StringArray::from(vec![split; rows]);
    let image = FixedSizeBinaryArray::try_new((n * n * 3) as i32, images.into(), None)
        .expect("fixed-size images: this is a bug in pipeline");
    let structs = StructArray::new(
        object_fields(),
        vec![
            Arc::new(UInt16Array::from(ids)) as ArrayRef,
            Arc::new(Float32Array::from(xs)),
            Arc::new(Float32Array::from(ys)),
            Arc::new(Float32Array::from(thetas)),
        ],
        None,
    );
    let objects = ListArray::new(
        Arc::new(Field::new_list_field(DataType::Struct(object_fields()), false)),
        OffsetBuffer::new(offsets.into()),
        Arc::new(structs),
        None,
    );
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(seq)),
        Arc::new(UInt16Array::from(t)),
        Arc::new(split_col),
        Arc::new(image),
        vec5_column(state),
        vec5_column(action),
        Arc::new(objects),
    ];
    let schema = schema(n, metadata.into_iter().collect());
    RecordBatch::try_new(Arc::new(schema), columns)
        .expect("consistent columns: this is a bug in pipeline")
}

/// A frames table as read: typed views of its columns and an index by `(seq_id, t)`.
pub struct FramesView<'a> {
    pub resolution: usize,
    seq_id: &'a UInt32Array,
    t: &'a UInt16Array,
    splits: &'a StringArray,
    image: &'a FixedSizeBinaryArray,
    state: &'a Float32Array,
    action: &'a Float32Array,
    index: HashMap<(u32, u16), usize>,
}

fn column<'a>(batch: &'a RecordBatch, name: &'static str) -> Result<&'a ArrayRef, FramesError> {
    batch.column_by_name(name).ok_or(FramesError::MissingColumn(name))
}

fn wrong(column: &'static str, found: &DataType, expected: impl ToString) -> FramesError {
    FramesError::WrongType { column, found: found.to_string(), expected: expected.to_string() }
}

fn vec5<'a>(batch: &'a RecordBatch, name: &'static str) -> Result<&'a Float32Array, FramesError> {
    let c = column(batch, name)?;
    c.as_fixed_size_list_opt()
        .filter(|l| l.value_length() == 5 && l.null_count() == 0)
        .and_then(|l| l.values().as_primitive_opt::<Float32Type>())
        .ok_or_else(|| wrong(name, c.data_type(), vec5_type()))
}

impl<'a> FramesView<'a> {
    /// Reads and checks a frames table (column types, resolution, no nulls, unique frames).
    pub fn new(batch: &'a RecordBatch) -> Result<Self, FramesError> {
        let res = batch
            .schema_ref()
            .metadata()
            .get(RESOLUTION_KEY)
            .ok_or_else(|| FramesError::Resolution("missing".into()))?
            .parse::<usize>()
            .map_err(|e| FramesError::Resolution(e.to_string()))?;
        let c = column(batch, "seq_id")?;
        let seq_id = c
            .as_primitive_opt::<UInt32Type>()
            .ok_or_else(|| wrong("seq_id", c.data_type(), "UInt32"))?;
        let c = column(batch, "t")?;
        let t = c
            .as_primitive_opt::<UInt16Type>()
            .ok_or_else(|| wrong("t", c.data_type(), "UInt16"))?;
        let c = column(batch, "split")?;
        let splits =
            c.as_string_opt::<i32>().ok_or_else(|| wrong("split", c.data_type(), split_type()))?;
        let c = column(batch, "image")?;
        let image = c
            .as_fixed_size_binary_opt()
            .filter(|a| a.value_length() as usize == res * res * 3)
            .ok_or_else(|| {
                wrong("image", c.data_type(), DataType::FixedSizeBinary((res * res * 3) as i32))
            })?;
        let state = vec5(batch, "state")?;
        let action = vec5(batch, "action")?;
        let mut index = HashMap::with_capacity(batch.num_rows());
        for row in 0..batch.num_rows() {
            if seq_id.is_null(row) || t.is_null(row) || splits.is_null(row) || image.is_null(row) {
                return Err(FramesError::Null(row));
            }
            let key = (seq_id.value(row), t.value(row));
            if index.insert(key, row).is_some() {
                return Err(FramesError::Duplicate(key.0, key.1));
            }
        }
        Ok(Self { resolution: res, seq_id, t, splits, image, state, action, index })
    }

    pub fn len(&self) -> usize {
        self.seq_id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The row of frame `(seq_id, t)`.
    pub fn row(&self, seq_id: u32, t: u16) -> Option<usize> {
        self.index.get(&(seq_id, t)).copied()
    }

    pub fn seq_id(&self, row: usize) -> u32 {
        self.seq_id.value(row)
    }

    pub fn t(&self, row: usize) -> u16 {
        self.t.value(row)
    }

    pub fn split(&self, row: usize) -> &'a str {
        self.splits.value(row)
    }

    pub fn image(&self, row: usize) -> &'a [u8] {
        self.image.value(row)
    }

    pub fn state(&self, row: usize) -> [f32; 5] {
        std::array::from_fn(|k| self.state.value(row * 5 + k))
    }

    pub fn action(&self, row: usize) -> [f32; 5] {
        std::array::from_fn(|k| self.action.value(row * 5 + k))
    }
}
