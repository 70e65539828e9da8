//! The `log` artifact: one row per training iteration.
//!
//! | column | type | content |
//! |---|---|---|
//! | `iteration` | `uint64` | iterations done after this row's (1-based, continuing a resumed checkpoint) |
//! | `loss_d` | `float64` | BCE(D(x), 0.8) + BCE(D(G(z)), 0) on this iteration's batches |
//! | `loss_g` | `float64` | −log D(G(z)) (weighted by the quality weights in `pg_finetune`) |
//! | `d_real`, `d_fake` | `float64` | mean D output on the real and on the generated batch |
//! | `d_updated` | `bool` | whether the accuracy gate let the discriminator update |
//! | `quality_mean` | `float64`, nullable | mean quality over the generated batch (null in plain training) |
//! | `quality_std` | `float64`, nullable | its standard deviation (only written by `pg_finetune`) |
//!
//! Wall times are not in the table (they would make two runs of one seed differ byte for byte);
//! the stage's progress messages and the run's events carry them.

use std::sync::Arc;

use arrow::array::{ArrayRef, BooleanArray, Float64Array, UInt64Array};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use gan::LogRow;

/// The log table of `rows`; `with_quality_std` adds the `quality_std` column.
pub fn log_table(
    rows: &[LogRow],
    with_quality_std: bool,
) -> Result<RecordBatch, arrow::error::ArrowError> {
    let f = |get: fn(&LogRow) -> f64| -> ArrayRef {
        Arc::new(Float64Array::from_iter_values(rows.iter().map(get)))
    };
    let mut fields = vec![
        Field::new("iteration", DataType::UInt64, false),
        Field::new("loss_d", DataType::Float64, false),
        Field::new("loss_g", DataType::Float64, false),
        Field::new("d_real", DataType::Float64, false),
        Field::new("d_fake", DataType::Float64, false),
        Field::new("d_updated", DataType::Boolean, false),
        Field::new("quality_mean", DataType::Float64, true),
    ];
    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.iteration))),
        f(|r| r.loss_d),
        f(|r| r.loss_g),
        f(|r| r.d_real),
        f(|r| r.d_fake),
        Arc::new(BooleanArray::from_iter(rows.iter().map(|r| Some(r.d_updated)))),
        Arc::new(Float64Array::from_iter(rows.iter().map(|r| r.quality_mean))),
    ];
    if with_quality_std {
        fields.push(Field::new("quality_std", DataType::Float64, true));
        columns.push(Arc::new(Float64Array::from_iter(rows.iter().map(|r| r.quality_std))));
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), columns)
}
