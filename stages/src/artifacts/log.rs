//! The `log` artifact: one row per training iteration.
//!
//! | column | type | content |
//! |---|---|---|
//! | `iteration` | `uint64` | iterations done after this row's (1-based, continuing a resumed checkpoint) |
//! | `loss_d` | `float64` | the discriminator's loss, BCE(D(x), 0.8) + BCE(D(G(z)), 0) on this iteration's batches (weighted per object by `pg_finetune`'s `discriminator: weighted / importance`) |
//! | `loss_g` | `float64` | −log D(G(z)) (weighted by the quality weights in `pg_finetune`) |
//! | `d_real`, `d_fake` | `float64` | mean D output on the real and on the generated batch |
//! | `d_updated` | `bool` | whether the discriminator updated (the accuracy gate, when there is one, let it) |
//! | `quality_mean` | `float64`, nullable | mean black-box quality over the generated batch (null in `train_gan`) |
//!
//! `pg_finetune` adds, per iteration:
//!
//! | column | type | content |
//! |---|---|---|
//! | `quality_std` | `float64` | the quality's standard deviation over the batch (population) |
//! | `quality_d_corr` | `float64`, nullable | Pearson's correlation of D(G(z)) (the generator step's frozen D) with the quality; null when either has no spread |
//! | `effective_batch` | `float64` | (Σw)²/Σw² of the generator's weights: the batch size for constant weights |
//! | `weight_mean` | `float64` | the mean generator weight: 1 for `constant`, `rank`, `exponential`; near 1 for `paper` and `shuffled` (they clip at 0 and 2); free for `advantage` |
//! | `surrogate_corr` | `float64`, nullable | the correlation of the surrogate's prediction with the quality, before it trained on the batch; null without a surrogate or before its first batch |
//!
//! Wall times are not in the table (they would make two runs of one seed differ byte for byte);
//! the stage's progress messages and the run's events carry them.

use std::sync::Arc;

use arrow::array::{Array, ArrayRef, AsArray, BooleanArray, Float64Array, UInt64Array};
use arrow::datatypes::{DataType, Field, Float64Type, Schema, UInt64Type};
use arrow::record_batch::RecordBatch;
use gan::LogRow;

/// The finetune's columns after `quality_mean`: name, getter, nullable.
type Extra = (&'static str, fn(&LogRow) -> Option<f64>, bool);

const FINETUNE: [Extra; 5] = [
    ("quality_std", |r| r.quality_std, true),
    ("quality_d_corr", |r| r.quality_d_corr, true),
    ("effective_batch", |r| r.effective_batch, false),
    ("weight_mean", |r| r.weight_mean, false),
    ("surrogate_corr", |r| r.surrogate_corr, true),
];

/// The log table of `rows`; `finetune` adds the columns of `pg_finetune`.
pub fn log_table(rows: &[LogRow], finetune: bool) -> Result<RecordBatch, arrow::error::ArrowError> {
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
    if finetune {
        for (name, get, nullable) in FINETUNE {
            fields.push(Field::new(name, DataType::Float64, nullable));
            let values: Vec<Option<f64>> = rows.iter().map(get).collect();
            if !nullable && values.iter().any(Option::is_none) {
                return Err(arrow::error::ArrowError::InvalidArgumentError(format!(
                    "a finetune log row without `{name}`: this is a bug in pipeline"
                )));
            }
            columns.push(Arc::new(Float64Array::from(values)));
        }
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), columns)
}

/// The rows of a log table of [`log_table`] (`seconds` is not in the table and reads as 0).
pub fn log_rows(t: &RecordBatch) -> Result<Vec<LogRow>, String> {
    let column = |name: &str| t.column_by_name(name).ok_or(format!("its log has no `{name}`"));
    let f64s = |name: &str| -> Result<Vec<Option<f64>>, String> {
        if t.column_by_name(name).is_none() && FINETUNE.iter().any(|(n, _, _)| *n == name) {
            return Ok(vec![None; t.num_rows()]);
        }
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
    let extra: Vec<Vec<Option<f64>>> =
        FINETUNE.iter().map(|(name, _, _)| f64s(name)).collect::<Result<_, _>>()?;
    Ok((0..t.num_rows())
        .map(|i| LogRow {
            iteration: iteration[i],
            loss_d: loss_d[i],
            loss_g: loss_g[i],
            d_real: d_real[i],
            d_fake: d_fake[i],
            d_updated: updated.is_valid(i) && updated.value(i),
            quality_mean: quality_mean[i],
            quality_std: extra[0][i],
            quality_d_corr: extra[1][i],
            effective_batch: extra[2][i],
            weight_mean: extra[3][i],
            surrogate_corr: extra[4][i],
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
                quality_mean: Some(i as f64 / 7.0),
                quality_std: Some(f64::MIN_POSITIVE),
                quality_d_corr: (i > 1).then_some(-0.25 * i as f64),
                effective_batch: Some(15.5 / i as f64),
                weight_mean: Some(1.0 + 1e-9 * i as f64),
                surrogate_corr: (i == 2).then_some(0.875),
                seconds: 0.0,
            })
            .collect();
        let back = log_rows(&log_table(&rows, true).unwrap()).unwrap();
        assert_eq!(back, rows);
        let plain = log_table(&rows, false).unwrap();
        assert_eq!(plain.num_columns(), 7, "train_gan's log keeps its seven columns");
        let back = log_rows(&plain).unwrap();
        assert!(back.iter().all(|r| r.quality_std.is_none() && r.effective_batch.is_none()));
        assert_eq!(back[1].quality_mean, rows[1].quality_mean);
        let mut missing = rows.clone();
        missing[0].effective_batch = None;
        assert!(log_table(&missing, true).is_err());
    }
}
