//! The `summary` stage kind: one row of statistics per named series of scores, and the shift of
//! each series against a reference series in units of the reference's standard deviation (the
//! paper's "−0.5 std").
//!
//! The series are the `score` columns of the scores tables, or the column that `column` names
//! (float64 or integer, such as the `components` stage's `solids` and `voids`).
//!
//! Definitions, fixed here because they are part of the output:
//! - `n`: finite scores; `nan_count`: NaN or null scores, dropped before anything is computed.
//! - `mean`: the arithmetic mean; `std`: the *sample* standard deviation (divisor n − 1), null
//!   when n = 1.
//! - `median`: the middle value, or the mean of the two middle values when n is even.
//! - `mode`: for an integer-valued series (every score a whole number, such as component counts)
//!   the most frequent value, the smallest on ties; otherwise the center of the most populated
//!   of `mode_bins` equal-width bins spanning `[min, max]` (numpy's binning, see `series`), the
//!   lowest such bin on ties; for a constant series, its value.
//! - `shift_std`: (mean − mean_ref) / std_ref for the series named by `reference`; null without a
//!   reference, or when the reference's std is null or zero.

use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, Int64Array, StringArray};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifacts::{SCORES, SUMMARY};
use crate::series::{read_series, Bins, Series};

/// The `summary` kind.
pub struct Summary;

/// The `with:` block of `summary`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SummaryParams {
    /// The series that `shift_std` is measured against: (mean − mean_ref) / std_ref. Without one,
    /// `shift_std` is null.
    pub reference: Option<String>,
    /// Series whose rows come first, in this order; the others follow in name order.
    pub order: Vec<String>,
    /// Equal-width bins over [min, max] whose most populated one gives the mode of a series that
    /// is not integer-valued (its center is reported).
    pub mode_bins: u32,
    /// The column of each scores table that is summarized: `score`, or another float64 or
    /// integer column (the `components` stage's `solids` or `voids`).
    pub column: String,
}

impl Default for SummaryParams {
    fn default() -> Self {
        Self { reference: None, order: Vec::new(), mode_bins: 30, column: "score".into() }
    }
}

impl StageKind for Summary {
    type Params = SummaryParams;
    const KIND: &'static str = "summary";
    const VERSION: u32 = 1;
    const DOC: &'static str =
        "statistics per named series of scores (n, mean, sample std, median, \
        mode, min, max) and each series' shift against a reference in standard deviations";
    const INPUTS: &'static [Port] = &[Port::variadic(
        "series",
        SCORES,
        "any number of scores tables; the name each is connected under labels its row",
    )];
    const OUTPUTS: &'static [Port] = &[Port::new(
        "summary",
        SUMMARY,
        "one row per series: series, n, mean, std, median, mode, min, max, shift_std, nan_count",
    )];

    fn validate(params: &SummaryParams) -> Result<(), ParamError> {
        if params.mode_bins == 0 {
            return Err(ParamError::new("mode_bins", "must be at least 1"));
        }
        if params.column.is_empty() {
            return Err(ParamError::new("column", "must name a column"));
        }
        if params.reference.as_deref() == Some("") {
            return Err(ParamError::new("reference", "must name a series"));
        }
        Ok(())
    }

    fn run(params: &SummaryParams, ctx: &Context) -> Result<Outputs, StageError> {
        let series = read_series(ctx, &params.order, &params.column)?;
        let stats: Vec<Stats> =
            series.iter().map(|s| Stats::of(s, params.mode_bins as usize)).collect();
        let reference = match &params.reference {
            None => None,
            Some(name) => match series.iter().position(|s| &s.name == name) {
                Some(i) => Some(&stats[i]),
                None => {
                    let all: Vec<_> = series.iter().map(|s| s.name.as_str()).collect();
                    return Err(StageError::failed(format!(
                        "reference series `{name}` is not connected (connected: {})",
                        all.join(", ")
                    )));
                }
            },
        };
        let shifts: Vec<Option<f64>> =
            stats.iter().map(|s| reference.and_then(|r| s.shift_against(r))).collect();
        let table = summary_table(&series, &stats, &shifts).map_err(StageError::other)?;
        Ok(Outputs::from([("summary".to_string(), Artifact::Table(table))]))
    }
}

/// The statistics of one series (see the module docs for the definitions).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Stats {
    pub n: usize,
    pub mean: f64,
    pub std: Option<f64>,
    pub median: f64,
    pub mode: f64,
    pub min: f64,
    pub max: f64,
    pub nan_count: u64,
}

impl Stats {
    pub fn of(series: &Series, mode_bins: usize) -> Self {
        let values = &series.values;
        let n = values.len();
        let mean = series.mean();
        // Two passes: the sum of squared deviations from the mean, not E[x²] − E[x]².
        let std = (n > 1).then(|| {
            let ss: f64 = values.iter().map(|v| (v - mean) * (v - mean)).sum();
            (ss / (n - 1) as f64).sqrt()
        });
        let mut sorted = values.clone();
        sorted.sort_by(f64::total_cmp);
        let median =
            if n % 2 == 1 { sorted[n / 2] } else { 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]) };
        let (min, max) = (sorted[0], sorted[n - 1]);
        let mode = if min == max {
            min
        } else if sorted.iter().all(|v| v.fract() == 0.0) {
            most_frequent(&sorted)
        } else {
            let bins = Bins::spanning(min, max, mode_bins);
            let counts = bins.counts(values);
            let best = counts.iter().max().copied().unwrap_or(0);
            let i = counts.iter().position(|&c| c == best).unwrap_or(0);
            bins.center(i)
        };
        Self { n, mean, std, median, mode, min, max, nan_count: series.nan_count }
    }

    /// (mean − mean_ref) / std_ref, or `None` when the reference's std is undefined or zero.
    pub fn shift_against(&self, reference: &Stats) -> Option<f64> {
        match reference.std {
            Some(std) if std > 0.0 => Some((self.mean - reference.mean) / std),
            _ => None,
        }
    }
}

/// The most frequent value of a sorted, non-empty slice; the smallest on ties.
fn most_frequent(sorted: &[f64]) -> f64 {
    let (mut best, mut best_count) = (sorted[0], 0);
    let mut i = 0;
    while i < sorted.len() {
        let run = sorted[i..].iter().take_while(|&&v| v == sorted[i]).count();
        if run > best_count {
            (best, best_count) = (sorted[i], run);
        }
        i += run;
    }
    best
}

/// The `summary` table: one row per series in the given order.
fn summary_table(
    series: &[Series],
    stats: &[Stats],
    shifts: &[Option<f64>],
) -> Result<RecordBatch, arrow::error::ArrowError> {
    let f64s = |f: fn(&Stats) -> f64| -> ArrayRef {
        Arc::new(Float64Array::from_iter_values(stats.iter().map(f)))
    };
    let schema = Schema::new(vec![
        Field::new("series", DataType::Utf8, false),
        Field::new("n", DataType::Int64, false),
        Field::new("mean", DataType::Float64, false),
        Field::new("std", DataType::Float64, true),
        Field::new("median", DataType::Float64, false),
        Field::new("mode", DataType::Float64, false),
        Field::new("min", DataType::Float64, false),
        Field::new("max", DataType::Float64, false),
        Field::new("shift_std", DataType::Float64, true),
        Field::new("nan_count", DataType::Int64, false),
    ]);
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(series.iter().map(|s| s.name.as_str()))),
        Arc::new(Int64Array::from_iter_values(stats.iter().map(|s| s.n as i64))),
        f64s(|s| s.mean),
        Arc::new(stats.iter().map(|s| s.std).collect::<Float64Array>()),
        f64s(|s| s.median),
        f64s(|s| s.mode),
        f64s(|s| s.min),
        f64s(|s| s.max),
        Arc::new(shifts.iter().copied().collect::<Float64Array>()),
        Arc::new(Int64Array::from_iter_values(stats.iter().map(|s| s.nan_count as i64))),
    ];
    RecordBatch::try_new(Arc::new(schema), columns)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::series::tests::scores;
    use arrow::array::Array;
    use engine::{Registry, Stage};

    fn ctx(series: &[(&str, &[f64])]) -> Context {
        Context::for_test(series.iter().map(|(n, v)| (n.to_string(), scores(v))), 0)
    }

    fn run(params: SummaryParams, series: &[(&str, &[f64])]) -> RecordBatch {
        match Summary::run(&params, &ctx(series)).unwrap().remove("summary") {
            Some(Artifact::Table(t)) => t,
            other => panic!("expected a table, got {other:?}"),
        }
    }

    fn column<'a>(t: &'a RecordBatch, name: &str) -> &'a Float64Array {
        t.column_by_name(name).unwrap().as_any().downcast_ref().unwrap()
    }

    fn stats(values: &[f64]) -> Stats {
        let s = Series { name: "s".into(), values: values.to_vec(), nan_count: 0 };
        Stats::of(&s, 30)
    }

    fn close(a: f64, b: f64, rel: f64) -> bool {
        (a - b).abs() <= rel * a.abs().max(b.abs()).max(f64::MIN_POSITIVE)
    }

    #[test]
    fn statistics_match_hand_computed_values() {
        // Deviations from the mean 4: −3, −2, −1, 0, 6; squares sum to 50; 50 / (5 − 1) = 12.5.
        let s = stats(&[10.0, 2.0, 1.0, 4.0, 3.0]);
        assert_eq!((s.n, s.mean, s.median, s.min, s.max), (5, 4.0, 3.0, 1.0, 10.0));
        assert!(close(s.std.unwrap(), 12.5f64.sqrt(), 1e-15));
        assert_eq!(s.mode, 1.0, "all distinct integers: the smallest");

        let s = stats(&[4.5, 1.5, 2.5, 3.5]);
        assert_eq!(s.median, 3.0, "even n: the mean of the two middle values");
        assert!(close(s.std.unwrap(), (5.0f64 / 3.0).sqrt(), 1e-15));
    }

    #[test]
    fn integer_mode_is_the_smallest_most_frequent_value() {
        assert_eq!(stats(&[3.0, 1.0, 3.0, 2.0, 2.0, 5.0]).mode, 2.0);
        assert_eq!(stats(&[12.0, 1.0, 12.0, 12.0, 1.0]).mode, 12.0);
        assert_eq!(stats(&[-2.0, 7.0, -2.0]).mode, -2.0);
    }

    #[test]
    fn continuous_mode_is_the_center_of_the_fullest_bin() {
        let s = Series { name: "s".into(), values: vec![0.0, 0.1, 0.15, 0.9, 1.0], nan_count: 0 };
        // Two bins [0, 0.5) and [0.5, 1]: 3 and 2 values.
        assert_eq!(Stats::of(&s, 2).mode, 0.25);
        // Four bins of 0.25: 3, 0, 0, 2.
        assert_eq!(Stats::of(&s, 4).mode, 0.125);
        // Ties go to the lowest bin: [0, 0.5) and [0.5, 1] hold 2 each.
        let s = Series { name: "s".into(), values: vec![0.0, 0.1, 0.6, 1.0], nan_count: 0 };
        assert_eq!(Stats::of(&s, 2).mode, 0.25);
    }

    #[test]
    fn a_single_value_has_no_std_and_a_constant_series_no_shift_reference() {
        let s = stats(&[2.5]);
        assert_eq!((s.n, s.mean, s.median, s.mode, s.std), (1, 2.5, 2.5, 2.5, None));
        let constant = stats(&[0.5, 0.5]);
        assert_eq!(constant.std, Some(0.0));
        assert_eq!(constant.mode, 0.5);
        assert_eq!(stats(&[1.0]).shift_against(&constant), None);
    }

    #[test]
    fn the_table_has_one_row_per_series_with_the_shift_against_the_reference() {
        let params = SummaryParams { reference: Some("plain".into()), ..Default::default() };
        // plain: mean 2, sample std √2; pg: mean 4, so its shift is 2 / √2 = √2.
        let t = run(params, &[("plain", &[1.0, 3.0]), ("pg", &[3.0, f64::NAN, 5.0])]);
        let names: Vec<_> = t.schema().fields().iter().map(|f| f.name().clone()).collect();
        let expected = [
            "series",
            "n",
            "mean",
            "std",
            "median",
            "mode",
            "min",
            "max",
            "shift_std",
            "nan_count",
        ];
        assert_eq!(names, expected);
        let series = t.column(0).as_any().downcast_ref::<StringArray>().unwrap();
        assert_eq!(series.iter().collect::<Vec<_>>(), [Some("pg"), Some("plain")]);
        let ints = |name| -> Vec<i64> {
            let c = t.column_by_name(name).unwrap().as_any().downcast_ref::<Int64Array>();
            c.unwrap().values().to_vec()
        };
        assert_eq!(ints("n"), [2, 2]);
        assert_eq!(ints("nan_count"), [1, 0]);
        assert_eq!(column(&t, "mean").values().to_vec(), [4.0, 2.0]);
        let shift = column(&t, "shift_std");
        assert!(close(shift.value(0), 2f64.sqrt(), 1e-15));
        assert_eq!(shift.value(1), 0.0);
        assert_eq!(shift.null_count(), 0);
    }

    #[test]
    fn without_a_reference_the_shift_is_null_and_order_sets_the_rows() {
        let params = SummaryParams { order: vec!["b".into()], ..Default::default() };
        let t = run(params, &[("a", &[1.0, 2.0]), ("b", &[7.0])]);
        let series = t.column(0).as_any().downcast_ref::<StringArray>().unwrap();
        assert_eq!(series.iter().collect::<Vec<_>>(), [Some("b"), Some("a")]);
        assert_eq!(column(&t, "shift_std").null_count(), 2);
        assert!(column(&t, "std").is_null(0), "n = 1: no sample std");
        assert!(column(&t, "std").is_valid(1));
    }

    /// `column: voids` summarizes the `components` stage's integer `voids` column.
    #[test]
    fn another_column_is_summarized_as_float64() {
        use arrow::array::UInt32Array;
        use arrow::datatypes::{Field, Schema};
        let table = |score: Vec<f64>, voids: Vec<u32>| {
            let schema = Schema::new(vec![
                Field::new("score", DataType::Float64, false),
                Field::new("voids", DataType::UInt32, false),
            ]);
            let columns: Vec<ArrayRef> =
                vec![Arc::new(Float64Array::from(score)), Arc::new(UInt32Array::from(voids))];
            Artifact::Table(RecordBatch::try_new(Arc::new(schema), columns).unwrap())
        };
        let ctx = Context::for_test(
            [
                ("pg".to_string(), table(vec![9.0, 9.0, 9.0], vec![1, 2, 6])),
                ("plain".to_string(), table(vec![1.0, 2.0, 3.0], vec![2, 4, 6])),
            ],
            0,
        );
        let params = SummaryParams {
            reference: Some("plain".into()),
            column: "voids".into(),
            ..Default::default()
        };
        let t = match Summary::run(&params, &ctx).unwrap().remove("summary") {
            Some(Artifact::Table(t)) => t,
            other => panic!("expected a table, got {other:?}"),
        };
        assert_eq!(column(&t, "mean").values().to_vec(), [3.0, 4.0]);
        assert_eq!(column(&t, "median").values().to_vec(), [2.0, 4.0]);
        // plain: sample std 2; pg's shift (3 − 4) / 2.
        assert_eq!(column(&t, "shift_std").value(0), -0.5);
        let missing = SummaryParams { column: "solids".into(), ..Default::default() };
        let e = Summary::run(&missing, &ctx).unwrap_err().to_string();
        assert_eq!(e, "input `pg`: no `solids` column (columns: score, voids)");
    }

    #[test]
    fn errors_name_the_series() {
        let params = SummaryParams { reference: Some("plian".into()), ..Default::default() };
        let e = Summary::run(&params, &ctx(&[("pg", &[1.0]), ("plain", &[2.0])])).unwrap_err();
        assert_eq!(
            e.to_string(),
            "reference series `plian` is not connected (connected: pg, plain)"
        );
        let e = Summary::run(&SummaryParams::default(), &ctx(&[("pg", &[1.0]), ("plain", &[])]));
        assert!(e.unwrap_err().to_string().contains("series `plain` is empty"));
    }

    #[test]
    fn parameters_have_defaults_and_are_validated() {
        let mut registry = Registry::default();
        registry.register::<Summary>();
        let stage: &dyn Stage = registry.get("summary").unwrap();
        let resolved = stage.resolve(&serde_json::json!({})).unwrap();
        assert_eq!(
            resolved,
            serde_json::json!({"reference": null, "order": [], "mode_bins": 30, "column": "score"})
        );
        let e = stage.resolve(&serde_json::json!({"mode_bins": 0})).unwrap_err();
        assert_eq!(e.path, "mode_bins");
        let e = stage.resolve(&serde_json::json!({"referense": "pg"})).unwrap_err();
        assert_eq!(e.path, "referense");
        assert!(stage.resolve(&serde_json::json!({"mode_bins": -3})).is_err());
    }

    /// Statistics of the numpy fixture (`tools/gen_series_fixture.py`), continuous and integer.
    #[test]
    fn statistics_match_numpy() {
        let fixture: serde_json::Value =
            serde_json::from_str(include_str!("../fixtures/series_numpy.json")).unwrap();
        let mode_bins = fixture["mode_bins"].as_u64().unwrap() as usize;
        let series = fixture["series"].as_object().unwrap();
        assert_eq!(series.len(), 4);
        for (name, entry) in series {
            let values: Vec<f64> = entry["bits"]
                .as_array()
                .unwrap()
                .iter()
                .map(|b| f64::from_bits(b.as_u64().unwrap()))
                .collect();
            let s = Series { name: name.clone(), values, nan_count: 0 };
            let got = Stats::of(&s, mode_bins);
            let want = &entry["stats"];
            let want = |key: &str| want[key].as_f64().unwrap();
            assert_eq!(got.n as f64, want("n"), "{name}");
            for (key, value) in [
                ("mean", got.mean),
                ("std", got.std.unwrap()),
                ("median", got.median),
                ("mode", got.mode),
                ("min", got.min),
                ("max", got.max),
            ] {
                assert!(close(value, want(key), 1e-12), "{name}.{key}: {value} vs {}", want(key));
            }
        }
    }
}
