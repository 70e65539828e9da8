//! The `scores` artifact: one quality per object.
//!
//! | column | type | content |
//! |---|---|---|
//! | `id` | `uint32` | object id |
//! | `score` | `float64` | the quality (NaN where an object could not be evaluated at all) |
//! | … | any | per-kind detail columns, e.g. `grasps`, `nominal_mean`, `reason` |

use std::sync::Arc;

use arrow::array::{Array, ArrayRef, AsArray, Float64Array, UInt32Array};
use arrow::datatypes::{DataType, Field, Float64Type, Schema, UInt32Type};
use arrow::record_batch::RecordBatch;

/// Why a table is not a valid scores artifact.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ScoresError {
    #[error("missing column `{0}`")]
    MissingColumn(&'static str),
    #[error("column `{column}` has type {found}, expected {expected}")]
    WrongType { column: &'static str, found: String, expected: &'static str },
    #[error("row {row}: `{column}` is null")]
    Null { column: &'static str, row: usize },
}

/// A scores table: `ids` and `scores` (same length) followed by the detail columns, each a
/// field with an array of the same length.
///
/// # Panics
/// When lengths differ (a bug in the caller).
pub fn to_table(ids: &[u32], scores: &[f64], details: Vec<(Field, ArrayRef)>) -> RecordBatch {
    assert_eq!(ids.len(), scores.len(), "one score per id: this is a bug in pipeline");
    let mut fields = vec![
        Field::new("id", DataType::UInt32, false),
        Field::new("score", DataType::Float64, false),
    ];
    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(ids.to_vec())),
        Arc::new(Float64Array::from(scores.to_vec())),
    ];
    for (field, array) in details {
        fields.push(field);
        columns.push(array);
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), columns)
        .expect("consistent columns: this is a bug in pipeline")
}

/// The `id` and `score` columns of a scores table.
pub fn from_table(batch: &RecordBatch) -> Result<Vec<(u32, f64)>, ScoresError> {
    let ids = batch.column_by_name("id").ok_or(ScoresError::MissingColumn("id"))?;
    let ids = ids.as_primitive_opt::<UInt32Type>().ok_or_else(|| ScoresError::WrongType {
        column: "id",
        found: ids.data_type().to_string(),
        expected: "UInt32",
    })?;
    let scores = batch.column_by_name("score").ok_or(ScoresError::MissingColumn("score"))?;
    let scores =
        scores.as_primitive_opt::<Float64Type>().ok_or_else(|| ScoresError::WrongType {
            column: "score",
            found: scores.data_type().to_string(),
            expected: "Float64",
        })?;
    (0..batch.num_rows())
        .map(|row| {
            if ids.is_null(row) {
                Err(ScoresError::Null { column: "id", row })
            } else if scores.is_null(row) {
                Err(ScoresError::Null { column: "score", row })
            } else {
                Ok((ids.value(row), scores.value(row)))
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::StringArray;

    #[test]
    fn round_trips_ids_and_scores_with_details() {
        let reason: ArrayRef = Arc::new(StringArray::from(vec![None, Some("empty mesh")]));
        let table = to_table(
            &[3, 9],
            &[0.25, 0.0],
            vec![(Field::new("reason", DataType::Utf8, true), reason)],
        );
        assert_eq!(table.schema().field(2).name(), "reason");
        assert_eq!(from_table(&table).unwrap(), vec![(3, 0.25), (9, 0.0)]);
    }

    #[test]
    fn wrong_schema_is_named() {
        let table = RecordBatch::try_new(
            Arc::new(Schema::new(vec![Field::new("id", DataType::Float64, false)])),
            vec![Arc::new(Float64Array::from(vec![1.0]))],
        )
        .unwrap();
        assert_eq!(
            from_table(&table).unwrap_err().to_string(),
            "column `id` has type Float64, expected UInt32"
        );
    }
}
