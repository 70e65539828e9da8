//! Artifacts as bytes: Arrow record batches ⇄ Parquet with fixed writer properties, and files
//! stored as they are.
//!
//! The same table always gives the same bytes (so the same digest): compression is zstd at a
//! fixed level, `created_by` is fixed, statistics and page indexes (which could differ between
//! library versions) are off, and the row-group size is fixed. The artifact type's name and
//! version are written into the Parquet key-value metadata (`pipeline.artifact`,
//! `pipeline.artifact_version`); the batch's own schema metadata (for example `resolution`)
//! is kept through Arrow's embedded schema and comes back unchanged.

use std::sync::Arc;

use arrow::datatypes::Schema;
use arrow::record_batch::RecordBatch;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties, WriterVersion};

use crate::stage::{Artifact, ArtifactType, Form};

/// Parquet key-value metadata naming the artifact type.
pub const TYPE_KEY: &str = "pipeline.artifact";
/// Parquet key-value metadata holding the artifact type's version.
pub const VERSION_KEY: &str = "pipeline.artifact_version";
/// The `created_by` of every Parquet file (fixed: it must not change the bytes between builds).
pub const CREATED_BY: &str = "pipeline";
const ZSTD_LEVEL: i32 = 3;
const ROW_GROUP_ROWS: usize = 65536;

/// Why an artifact could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum ArtifactError {
    #[error("expected {expected}, got {got}")]
    WrongForm { expected: &'static str, got: &'static str },
    #[error("cannot write parquet")]
    Write(#[source] parquet::errors::ParquetError),
    #[error("cannot read parquet")]
    Read(#[source] parquet::errors::ParquetError),
    #[error("cannot read arrow data")]
    Arrow(#[source] arrow::error::ArrowError),
    #[error("the table is a `{found}` artifact, not `{expected}`")]
    WrongType { expected: String, found: String },
    #[error("cannot write csv (csv holds only flat columns)")]
    Csv(#[source] arrow::error::ArrowError),
}

fn form_name(a: &Artifact) -> &'static str {
    match a {
        Artifact::Table(_) => "a table",
        Artifact::File(_) => "a file",
    }
}

/// The bytes stored for `artifact` as type `ty`.
pub fn encode(artifact: &Artifact, ty: &ArtifactType) -> Result<Vec<u8>, ArtifactError> {
    match (artifact, ty.form) {
        (Artifact::Table(batch), Form::Table) => table_to_parquet(batch, ty),
        (Artifact::File(bytes), Form::File { .. }) => Ok(bytes.clone()),
        (a, Form::Table) => {
            Err(ArtifactError::WrongForm { expected: "a table", got: form_name(a) })
        }
        (a, Form::File { .. }) => {
            Err(ArtifactError::WrongForm { expected: "a file", got: form_name(a) })
        }
    }
}

/// The artifact of type `ty` stored as `bytes`.
pub fn decode(bytes: Vec<u8>, ty: &ArtifactType) -> Result<Artifact, ArtifactError> {
    match ty.form {
        Form::File { .. } => Ok(Artifact::File(bytes)),
        Form::Table => {
            let (batch, found) = parquet_to_table(bytes)?;
            match found {
                Some(name) if name != ty.name => {
                    Err(ArtifactError::WrongType { expected: ty.name.to_string(), found: name })
                }
                _ => Ok(Artifact::Table(batch)),
            }
        }
    }
}

/// The fixed writer properties.
pub fn writer_properties(ty: &ArtifactType) -> WriterProperties {
    WriterProperties::builder()
        .set_writer_version(WriterVersion::PARQUET_1_0)
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(ZSTD_LEVEL).unwrap_or_default()))
        .set_created_by(CREATED_BY.to_string())
        .set_statistics_enabled(EnabledStatistics::None)
        .set_write_page_header_statistics(false)
        .set_offset_index_disabled(true)
        .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
        .set_max_row_group_bytes(None)
        .set_key_value_metadata(Some(vec![
            KeyValue::new(TYPE_KEY.to_string(), ty.name.to_string()),
            KeyValue::new(VERSION_KEY.to_string(), ty.version.to_string()),
        ]))
        .build()
}

/// Parquet bytes of `batch`, tagged as `ty`.
pub fn table_to_parquet(batch: &RecordBatch, ty: &ArtifactType) -> Result<Vec<u8>, ArtifactError> {
    let mut out = Vec::new();
    let mut writer = ArrowWriter::try_new(&mut out, batch.schema(), Some(writer_properties(ty)))
        .map_err(ArtifactError::Write)?;
    writer.write(batch).map_err(ArtifactError::Write)?;
    writer.close().map_err(ArtifactError::Write)?;
    Ok(out)
}

/// The table in Parquet `bytes` (all row groups in one batch) and the artifact type name it is
/// tagged with, if any. The schema metadata is the batch's own, without the type tags.
pub fn parquet_to_table(bytes: Vec<u8>) -> Result<(RecordBatch, Option<String>), ArtifactError> {
    let builder = ParquetRecordBatchReaderBuilder::try_new(bytes::Bytes::from(bytes))
        .map_err(ArtifactError::Read)?;
    let mut metadata = builder.schema().metadata().clone();
    let found = metadata.remove(TYPE_KEY);
    metadata.remove(VERSION_KEY);
    let schema = Arc::new(Schema::new_with_metadata(builder.schema().fields().clone(), metadata));
    let rows = usize::try_from(builder.metadata().file_metadata().num_rows()).unwrap_or(0);
    let reader = builder.with_batch_size(rows.max(1)).build().map_err(ArtifactError::Read)?;
    let mut batches = Vec::new();
    for batch in reader {
        batches.push(batch.map_err(ArtifactError::Arrow)?);
    }
    let batch = arrow::compute::concat_batches(&schema, &batches).map_err(ArtifactError::Arrow)?;
    let batch = batch.with_schema(schema).map_err(ArtifactError::Arrow)?;
    Ok((batch, found))
}

/// One member's axis values (axis name → tag), as gathered inputs carry them.
pub type Tags = std::collections::BTreeMap<String, serde_json::Value>;

/// Schema metadata of a gathered table: the JSON list of its axis columns' names.
pub const AXES_KEY: &str = "pipeline.axes";

/// Why members of a gathered input could not be put into one table.
#[derive(Debug, thiserror::Error)]
pub enum GatherError {
    #[error("axis `{0}` has the name of a column of the gathered table; rename the axis")]
    Clash(String),
    #[error("the instances' tables have different columns")]
    Columns(#[source] arrow::error::ArrowError),
}

/// One table of every member's rows, in the given order, with one column per axis first
/// (named by the axis; int64 when every value is a whole number, float64 when every value is a
/// number, boolean, else utf8) and the axis names in the schema metadata under [`AXES_KEY`].
/// The other metadata is the first member's. This is what a stage sees on a `stage.port[*]`
/// input and what an `outputs:` entry `stage.port[*]` writes.
pub fn gather_tables(members: &[(&Tags, &RecordBatch)]) -> Result<RecordBatch, GatherError> {
    use arrow::array::{ArrayRef, BooleanArray, Float64Array, Int64Array, StringArray};
    use arrow::datatypes::{DataType, Field};
    use serde_json::Value;

    let axes: Vec<String> =
        members.first().map(|(t, _)| t.keys().cloned().collect()).unwrap_or_default();
    let first_schema = members.first().map(|(_, b)| b.schema());
    let mut fields: Vec<Field> = Vec::new();
    let mut kinds = Vec::new();
    for axis in &axes {
        if first_schema.as_ref().is_some_and(|s| s.field_with_name(axis).is_ok()) {
            return Err(GatherError::Clash(axis.clone()));
        }
        let values: Vec<&Value> = members.iter().filter_map(|(t, _)| t.get(axis)).collect();
        let ty = if values.iter().all(|v| v.as_i64().is_some()) {
            DataType::Int64
        } else if values.iter().all(|v| v.is_number()) {
            DataType::Float64
        } else if values.iter().all(|v| v.is_boolean()) {
            DataType::Boolean
        } else {
            DataType::Utf8
        };
        fields.push(Field::new(axis, ty.clone(), false));
        kinds.push(ty);
    }
    let mut metadata = first_schema.as_ref().map(|s| s.metadata().clone()).unwrap_or_default();
    metadata.insert(AXES_KEY.to_string(), serde_json::to_string(&axes).unwrap_or_default());
    if let Some(s) = &first_schema {
        fields.extend(s.fields().iter().map(|f| f.as_ref().clone()));
    }
    let schema = Arc::new(Schema::new_with_metadata(fields, metadata));
    let mut batches = Vec::with_capacity(members.len());
    for (tags, batch) in members {
        let n = batch.num_rows();
        let mut columns: Vec<ArrayRef> = Vec::with_capacity(schema.fields().len());
        for (axis, ty) in axes.iter().zip(&kinds) {
            let v = tags.get(axis).cloned().unwrap_or(Value::Null);
            let column: ArrayRef = match ty {
                DataType::Int64 => Arc::new(Int64Array::from(vec![v.as_i64().unwrap_or(0); n])),
                DataType::Float64 => {
                    Arc::new(Float64Array::from(vec![v.as_f64().unwrap_or(0.0); n]))
                }
                DataType::Boolean => {
                    Arc::new(BooleanArray::from(vec![v.as_bool().unwrap_or(false); n]))
                }
                _ => {
                    let text = match &v {
                        Value::String(s) => s.clone(),
                        other => other.to_string(),
                    };
                    Arc::new(StringArray::from(vec![text; n]))
                }
            };
            columns.push(column);
        }
        columns.extend(batch.columns().iter().cloned());
        batches.push(RecordBatch::try_new(schema.clone(), columns).map_err(GatherError::Columns)?);
    }
    if batches.is_empty() {
        return Ok(RecordBatch::new_empty(schema));
    }
    arrow::compute::concat_batches(&schema, &batches).map_err(GatherError::Columns)
}

/// The axis columns of a gathered table (empty for any other table).
pub fn gathered_axes(batch: &RecordBatch) -> Vec<String> {
    batch
        .schema()
        .metadata()
        .get(AXES_KEY)
        .and_then(|s| serde_json::from_str(s).ok())
        .unwrap_or_default()
}

/// `batch` as CSV with a header row.
pub fn table_to_csv(batch: &RecordBatch) -> Result<Vec<u8>, ArtifactError> {
    let mut out = Vec::new();
    {
        let mut writer = arrow::csv::WriterBuilder::new().with_header(true).build(&mut out);
        writer.write(batch).map_err(ArtifactError::Csv)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::{Array, Float64Array, ListArray, UInt32Array};
    use arrow::datatypes::{DataType, Field, Float64Type};
    use std::collections::HashMap;

    const T: ArtifactType = ArtifactType { name: "scores", form: Form::Table, version: 1 };

    fn table() -> RecordBatch {
        let list = ListArray::from_iter_primitive::<Float64Type, _, _>(vec![
            Some(vec![Some(1.0), Some(2.5)]),
            None,
            Some(vec![]),
        ]);
        let schema = Schema::new(vec![
            Field::new("id", DataType::UInt32, false),
            Field::new("score", DataType::Float64, false),
            Field::new("detail", list.data_type().clone(), true),
        ])
        .with_metadata(HashMap::from([("resolution".to_string(), "32".to_string())]));
        RecordBatch::try_new(
            Arc::new(schema),
            vec![
                Arc::new(UInt32Array::from(vec![0, 1, 2])),
                Arc::new(Float64Array::from(vec![0.5, f64::NAN, -1.0])),
                Arc::new(list),
            ],
        )
        .unwrap()
    }

    #[test]
    fn the_same_table_gives_the_same_bytes() {
        let a = table_to_parquet(&table(), &T).unwrap();
        let b = table_to_parquet(&table(), &T).unwrap();
        assert_eq!(a, b);
        // A table rebuilt from the decoded one (other buffers, same content) too.
        let (back, _) = parquet_to_table(a.clone()).unwrap();
        assert_eq!(table_to_parquet(&back, &T).unwrap(), a);
    }

    #[test]
    fn round_trips_with_metadata_and_type() {
        let bytes = table_to_parquet(&table(), &T).unwrap();
        let (back, found) = parquet_to_table(bytes.clone()).unwrap();
        assert_eq!(found.as_deref(), Some("scores"));
        assert_eq!(back.schema().metadata().get("resolution").map(String::as_str), Some("32"));
        assert_eq!(back.num_rows(), 3);
        assert_eq!(format!("{:?}", back.columns()), format!("{:?}", table().columns()));
        assert_eq!(back.schema(), table().schema());
        let other = ArtifactType { name: "meshes", form: Form::Table, version: 1 };
        assert!(matches!(decode(bytes, &other), Err(ArtifactError::WrongType { .. })));
    }

    #[test]
    fn the_writer_is_fixed() {
        let bytes = table_to_parquet(&table(), &T).unwrap();
        let reader = ParquetRecordBatchReaderBuilder::try_new(bytes::Bytes::from(bytes)).unwrap();
        let meta = reader.metadata().file_metadata();
        assert_eq!(meta.created_by(), Some(CREATED_BY));
        let kv = meta.key_value_metadata().unwrap();
        assert!(kv.iter().any(|k| k.key == VERSION_KEY && k.value.as_deref() == Some("1")));
        let column = reader.metadata().row_group(0).column(0);
        assert!(column.statistics().is_none());
        // The level is not stored in the file; the codec is.
        assert!(matches!(column.compression(), Compression::ZSTD(_)), "{:?}", column.compression());
    }

    #[test]
    fn files_are_stored_as_they_are_and_forms_are_checked() {
        let png =
            ArtifactType { name: "figure", form: Form::File { extension: "png" }, version: 1 };
        let bytes = encode(&Artifact::File(vec![1, 2, 3]), &png).unwrap();
        assert_eq!(bytes, vec![1, 2, 3]);
        assert_eq!(decode(bytes, &png).unwrap(), Artifact::File(vec![1, 2, 3]));
        assert!(encode(&Artifact::File(vec![]), &T).is_err());
        assert!(encode(&Artifact::Table(table()), &png).is_err());
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        assert!(parquet_to_table(b"PAR1 not really".to_vec()).is_err());
        assert!(parquet_to_table(Vec::new()).is_err());
    }

    #[test]
    fn gathering_adds_typed_axis_columns_and_names_them() {
        use serde_json::json;
        use std::collections::BTreeMap;
        let t = table().project(&[0, 1]).unwrap();
        let a = BTreeMap::from([("seed".to_string(), json!(3)), ("w".to_string(), json!("w4"))]);
        let b = BTreeMap::from([("seed".to_string(), json!(10)), ("w".to_string(), json!("w2"))]);
        let g = gather_tables(&[(&a, &t), (&b, &t)]).unwrap();
        assert_eq!(g.num_rows(), 6);
        assert_eq!(gathered_axes(&g), ["seed", "w"]);
        assert_eq!(g.schema().field(0).data_type(), &DataType::Int64);
        assert_eq!(g.schema().field(1).data_type(), &DataType::Utf8);
        assert_eq!(g.schema().field(2).name(), "id");
        assert_eq!(g.schema().metadata().get("resolution").map(String::as_str), Some("32"));
        let seeds = g.column(0).as_any().downcast_ref::<arrow::array::Int64Array>().unwrap();
        assert_eq!(seeds.values(), &[3, 3, 3, 10, 10, 10]);
        // Mixed numbers are floats; an axis named like a column is refused.
        let c = BTreeMap::from([("seed".to_string(), json!(0.5)), ("w".to_string(), json!("x"))]);
        let g = gather_tables(&[(&a, &t), (&c, &t)]).unwrap();
        assert_eq!(g.schema().field(0).data_type(), &DataType::Float64);
        let clash = BTreeMap::from([("score".to_string(), json!(1))]);
        assert!(matches!(gather_tables(&[(&clash, &t)]), Err(GatherError::Clash(_))));
        // The gathered table goes through Parquet with its axes.
        let bytes = table_to_parquet(&g, &T).unwrap();
        let (back, _) = parquet_to_table(bytes).unwrap();
        assert_eq!(gathered_axes(&back), ["seed", "w"]);
    }

    #[test]
    fn flat_tables_become_csv() {
        let t = table();
        let flat = t.project(&[0, 1]).unwrap();
        let csv = String::from_utf8(table_to_csv(&flat).unwrap()).unwrap();
        assert!(csv.starts_with("id,score\n0,0.5\n"), "{csv}");
    }
}
