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

use arrow::array::{Array, ArrayRef, AsArray, BooleanArray, Float64Array, UInt64Array};
use arrow::datatypes::{DataType, Field, Float64Type, Schema, UInt64Type};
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

/// The rows of a log table of [`log_table`] (`seconds` is not in the table and reads as 0).
pub fn log_rows(t: &RecordBatch) -> Result<Vec<LogRow>, String> {
    let column = |name: &str| t.column_by_name(name).ok_or(format!("its log has no `{name}`"));
    let f64s = |name: &str| -> Result<Vec<Option<f64>>, String> {
        let c = column(name)?;
        let c = c.as_primitive_opt::<Float64Type>().ok_or(format!("`{name}` is not float64"))?;
        Ok(c.iter().collect())
    };
    let required = |name: &str| -> Result<Vec<f64>, String> {
        f64s(name)?.into_iter().map(|v| v.ok_or(format!("`{name}` has a null"))).collect()
    };
    let iteration = column("iteration")?
        .as_primitive_opt::<UInt64Type>()
        .ok_or("`iteration` is not uint64")?
        .values()
        .to_vec();
    let updated = column("d_updated")?;
    let updated = updated.as_boolean_opt().ok_or("`d_updated` is not bool")?;
    let (loss_d, loss_g) = (required("loss_d")?, required("loss_g")?);
    let (d_real, d_fake) = (required("d_real")?, required("d_fake")?);
    let quality_mean = f64s("quality_mean")?;
    let quality_std = if t.column_by_name("quality_std").is_some() {
        f64s("quality_std")?
    } else {
        vec![None; t.num_rows()]
    };
    Ok((0..t.num_rows())
        .map(|i| LogRow {
            iteration: iteration[i],
            loss_d: loss_d[i],
            loss_g: loss_g[i],
            d_real: d_real[i],
            d_fake: d_fake[i],
            d_updated: updated.is_valid(i) && updated.value(i),
            quality_mean: quality_mean[i],
            quality_std: quality_std[i],
            seconds: 0.0,
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_come_back_from_the_table_exactly() {
        let rows: Vec<LogRow> = (1..=3u64)
            .map(|i| LogRow {
                iteration: i + 10,
                loss_d: 1.0 / i as f64,
                loss_g: std::f64::consts::PI * i as f64,
                d_real: 0.1 + 1e-17 * i as f64,
                d_fake: -0.0,
                d_updated: i % 2 == 0,
                quality_mean: (i > 1).then_some(i as f64 / 7.0),
                quality_std: Some(f64::MIN_POSITIVE),
                seconds: 0.0,
            })
            .collect();
        let back = log_rows(&log_table(&rows, true).unwrap()).unwrap();
        assert_eq!(back, rows);
        let back = log_rows(&log_table(&rows, false).unwrap()).unwrap();
        assert!(back.iter().all(|r| r.quality_std.is_none()));
        assert_eq!(back[1].quality_mean, rows[1].quality_mean);
    }
}
