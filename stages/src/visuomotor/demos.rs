//! The `demos` artifact (`specs/visuomotor.md`, "Data"): one row per frame of the expert's
//! demonstrations in pick_sim.
//!
//! | column | type | content |
//! |---|---|---|
//! | `demo_id` | `uint32` | demonstration id |
//! | `t` | `uint16` | frame index (10 frames a second) |
//! | `task` | `utf8` | `pick` or `push` |
//! | `command` | `utf8` | the text command, e.g. `pick up red bowl`, `push blue box to the left` |
//! | `object` | `utf8` | the target: `bowl`, `towel`, `ball`, `plate`, `dumbbell` or `box` |
//! | `colour` | `utf8` | the target's color: `red`, `white`, `blue`, `yellow` or `black` |
//! | `image` | `fixed_size_binary(n·n·3)` | RGB, 8 bits, row-major HWC (push_sim's pixel convention) |
//! | `joints` | `fixed_size_list<float32, 7>` | the arm's joints in this frame (metadata `joints`); row t + 1 holds the targets commanded at t |
//! | `attention` | `fixed_size_binary(784)` | the target's segmentation, 28×28, one byte a cell: covered fraction × 255 |
//! | `disturbance` | `utf8` | `benign`, or `physical` when the expert recovers from a disturbance |
//!
//! Schema metadata: `resolution` (n), `pixel_convention`, `joints`, `attention`, `simulator`,
//! `fps`, `length`. Rows are ordered by `demo_id`, then `t`.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, AsArray, FixedSizeBinaryArray, FixedSizeListArray, Float32Array, StringArray,
    UInt16Array, UInt32Array,
};
use arrow::datatypes::{DataType, Field, Float32Type, Schema, UInt16Type, UInt32Type};
use arrow::record_batch::RecordBatch;
use engine::{ArtifactType, Form};
use visuomotor::sim::attention::CELLS;
use visuomotor::sim::Demo;

pub const DEMOS: ArtifactType = ArtifactType { name: "demos", form: Form::Table, version: 1 };

/// The schema metadata key holding the image side `n`.
pub const RESOLUTION_KEY: &str = "resolution";

/// Why a table is not a valid demos artifact.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DemosError {
    #[error("missing column `{0}`")]
    MissingColumn(&'static str),
    #[error("column `{column}` has type {found}, expected {expected}")]
    WrongType { column: &'static str, found: String, expected: String },
    #[error("schema metadata `resolution`: {0}")]
    Resolution(String),
    #[error("row {0}: null value")]
    Null(usize),
}

fn joints_type() -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new_list_field(DataType::Float32, false)), 7)
}

/// The schema of a demos table with `n×n` images and the given metadata.
pub fn schema(n: usize, metadata: HashMap<String, String>) -> Schema {
    let text = |name: &str| Field::new(name, DataType::Utf8, false);
    Schema::new(vec![
        Field::new("demo_id", DataType::UInt32, false),
        Field::new("t", DataType::UInt16, false),
        text("task"),
        text("command"),
        text("object"),
        text("colour"),
        Field::new("image", DataType::FixedSizeBinary((n * n * 3) as i32), false),
        Field::new("joints", joints_type(), false),
        Field::new("attention", DataType::FixedSizeBinary(CELLS as i32), false),
        text("disturbance"),
    ])
    .with_metadata(metadata)
}

/// A demos table of `n×n` images, with `metadata` (the resolution is added).
///
/// # Panics
/// When an image does not hold `n·n·3` bytes (a bug in the caller).
pub fn to_table(n: usize, demos: &[Demo], mut metadata: BTreeMap<String, String>) -> RecordBatch {
    metadata.insert(RESOLUTION_KEY.to_string(), n.to_string());
    let rows: usize = demos.iter().map(|d| d.steps.len()).sum();
    let (mut ids, mut ts) = (Vec::with_capacity(rows), Vec::with_capacity(rows));
    let mut text: [Vec<&str>; 5] = std::array::from_fn(|_| Vec::with_capacity(rows));
    let mut images = Vec::with_capacity(rows * n * n * 3);
    let mut joints = Vec::with_capacity(rows * 7);
    let mut attention = Vec::with_capacity(rows * CELLS);
    for d in demos {
        let row = [
            d.task.kind().name(),
            d.command.as_str(),
            d.task.object().name(),
            d.task.color().name(),
            d.condition.name(),
        ];
        for (k, s) in d.steps.iter().enumerate() {
            assert_eq!(s.image.len(), n * n * 3, "image size: this is a bug in pipeline");
            ids.push(d.spec.id);
            ts.push(k as u16);
            for (col, v) in text.iter_mut().zip(row) {
                col.push(v);
            }
            images.extend_from_slice(&s.image);
            joints.extend_from_slice(&s.joints);
            attention.extend_from_slice(&s.attention);
        }
    }
    let binary = |size: usize, bytes: Vec<u8>| -> ArrayRef {
        Arc::new(
            FixedSizeBinaryArray::try_new(size as i32, bytes.into(), None)
                .expect("fixed-size values: this is a bug in pipeline"),
        )
    };
    let field = Arc::new(Field::new_list_field(DataType::Float32, false));
    let joints = FixedSizeListArray::try_new(field, 7, Arc::new(Float32Array::from(joints)), None)
        .expect("seven values a row: this is a bug in pipeline");
    let [task, command, object, colour, disturbance] =
        text.map(|v| Arc::new(StringArray::from(v)) as ArrayRef);
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(ids)),
        Arc::new(UInt16Array::from(ts)),
        task,
        command,
        object,
        colour,
        binary(n * n * 3, images),
        Arc::new(joints),
        binary(CELLS, attention),
        disturbance,
    ];
    let schema = schema(n, metadata.into_iter().collect());
    RecordBatch::try_new(Arc::new(schema), columns)
        .expect("consistent columns: this is a bug in pipeline")
}

/// A demos table as read: typed views of its columns.
pub struct DemosView<'a> {
    pub resolution: usize,
    demo_id: &'a UInt32Array,
    t: &'a UInt16Array,
    command: &'a StringArray,
    image: &'a FixedSizeBinaryArray,
    joints: &'a Float32Array,
    attention: &'a FixedSizeBinaryArray,
    text: [&'a StringArray; 4],
}

fn column<'a>(batch: &'a RecordBatch, name: &'static str) -> Result<&'a ArrayRef, DemosError> {
    batch.column_by_name(name).ok_or(DemosError::MissingColumn(name))
}

fn wrong(column: &'static str, found: &DataType, expected: impl ToString) -> DemosError {
    DemosError::WrongType { column, found: found.to_string(), expected: expected.to_string() }
}

fn string<'a>(batch: &'a RecordBatch, name: &'static str) -> Result<&'a StringArray, DemosError> {
    let c = column(batch, name)?;
    c.as_string_opt::<i32>().ok_or_else(|| wrong(name, c.data_type(), DataType::Utf8))
}

fn binary<'a>(
    batch: &'a RecordBatch,
    name: &'static str,
    size: usize,
) -> Result<&'a FixedSizeBinaryArray, DemosError> {
    let c = column(batch, name)?;
    c.as_fixed_size_binary_opt()
        .filter(|a| a.value_length() as usize == size)
        .ok_or_else(|| wrong(name, c.data_type(), DataType::FixedSizeBinary(size as i32)))
}

impl<'a> DemosView<'a> {
    /// Reads and checks a demos table (column types, resolution, no nulls).
    pub fn new(batch: &'a RecordBatch) -> Result<Self, DemosError> {
        let res = batch
            .schema_ref()
            .metadata()
            .get(RESOLUTION_KEY)
            .ok_or_else(|| DemosError::Resolution("missing".into()))?
            .parse::<usize>()
            .map_err(|e| DemosError::Resolution(e.to_string()))?;
        let c = column(batch, "demo_id")?;
        let demo_id = c
            .as_primitive_opt::<UInt32Type>()
            .ok_or_else(|| wrong("demo_id", c.data_type(), "UInt32"))?;
        let c = column(batch, "t")?;
        let t = c
            .as_primitive_opt::<UInt16Type>()
            .ok_or_else(|| wrong("t", c.data_type(), "UInt16"))?;
        let command = string(batch, "command")?;
        let text = [
            string(batch, "task")?,
            string(batch, "object")?,
            string(batch, "colour")?,
            string(batch, "disturbance")?,
        ];
        let image = binary(batch, "image", res * res * 3)?;
        let attention = binary(batch, "attention", CELLS)?;
        let c = column(batch, "joints")?;
        let joints = c
            .as_fixed_size_list_opt()
            .filter(|l| l.value_length() == 7 && l.null_count() == 0)
            .and_then(|l| l.values().as_primitive_opt::<Float32Type>())
            .ok_or_else(|| wrong("joints", c.data_type(), joints_type()))?;
        let columns: [&dyn Array; 6] = [demo_id, t, command, image, attention, text[0]];
        for row in 0..batch.num_rows() {
            let null =
                columns.iter().any(|c| c.is_null(row)) || text.iter().any(|c| c.is_null(row));
            if null {
                return Err(DemosError::Null(row));
            }
        }
        Ok(Self { resolution: res, demo_id, t, command, image, joints, attention, text })
    }

    pub fn len(&self) -> usize {
        self.demo_id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn demo_id(&self, row: usize) -> u32 {
        self.demo_id.value(row)
    }

    pub fn t(&self, row: usize) -> u16 {
        self.t.value(row)
    }

    pub fn task(&self, row: usize) -> &'a str {
        self.text[0].value(row)
    }

    pub fn command(&self, row: usize) -> &'a str {
        self.command.value(row)
    }

    pub fn object(&self, row: usize) -> &'a str {
        self.text[1].value(row)
    }

    pub fn colour(&self, row: usize) -> &'a str {
        self.text[2].value(row)
    }

    pub fn disturbance(&self, row: usize) -> &'a str {
        self.text[3].value(row)
    }

    pub fn image(&self, row: usize) -> &'a [u8] {
        self.image.value(row)
    }

    pub fn joints(&self, row: usize) -> [f32; 7] {
        std::array::from_fn(|k| self.joints.value(row * 7 + k))
    }

    pub fn attention(&self, row: usize) -> &'a [u8] {
        self.attention.value(row)
    }

    /// The task-focused frame of a row (`visuomotor::sim::attention::task_focused`).
    pub fn masked_image(&self, row: usize, threshold: u8) -> Vec<u8> {
        visuomotor::sim::attention::task_focused(
            self.image(row),
            self.resolution,
            self.attention(row),
            threshold,
        )
    }
}
