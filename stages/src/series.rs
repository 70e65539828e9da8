//! Named series of scores, as `histogram` and `summary` read them from their variadic input,
//! and the equal-width binning both of them use.
//!
//! A series is the `score` column (`float64`) of one `scores` table, labelled by the name of the
//! input it is connected under. NaN and null scores are dropped and counted (`nan_count`): they
//! mark objects that could not be evaluated. An infinite score is bad data and an error naming
//! the row. A series with no score left is an error naming the series.
//!
//! The binning follows `numpy.histogram` exactly: edges `lo + i·(hi − lo)/bins` with the last
//! edge exactly `hi`, every bin half-open `[lo_i, hi_i)` except the last, which is closed, and
//! values outside `[lo, hi]` left out. Without an explicit range the edges span the data, widened
//! by 0.5 on both sides when all values are equal.

use arrow::array::{Array, Float64Array};
use arrow::datatypes::DataType;
use engine::{Artifact, Context, StageError};

/// One named series: its finite scores in row order and the number of NaN or null ones dropped.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Series {
    pub name: String,
    pub values: Vec<f64>,
    pub nan_count: u64,
}

impl Series {
    /// The series in `artifact`, connected under `name`.
    pub fn from_artifact(name: &str, artifact: &Artifact) -> Result<Self, StageError> {
        Self::from_column(name, artifact, "score")
    }

    /// The series of the float64 or integer column `column` of `artifact` (integers, such as
    /// the `components` stage's `solids` and `voids` counts, read as float64).
    pub fn from_column(name: &str, artifact: &Artifact, column: &str) -> Result<Self, StageError> {
        let Artifact::Table(table) = artifact else {
            return Err(StageError::bad_input(name, "expected a scores table, got a file"));
        };
        let Some(array) = table.column_by_name(column) else {
            let columns: Vec<_> =
                table.schema().fields().iter().map(|f| f.name().clone()).collect();
            return Err(StageError::bad_input(
                name,
                format!("no `{column}` column (columns: {})", columns.join(", ")),
            ));
        };
        let cast;
        let array = if array.data_type().is_integer() {
            cast = arrow::compute::cast(array, &DataType::Float64).map_err(StageError::other)?;
            &cast
        } else {
            array
        };
        let Some(scores) = array.as_any().downcast_ref::<Float64Array>() else {
            return Err(StageError::bad_input(
                name,
                format!(
                    "column `{column}` is {}, expected {} (or an integer type)",
                    array.data_type(),
                    DataType::Float64
                ),
            ));
        };
        let mut values = Vec::with_capacity(scores.len());
        let mut nan_count = 0;
        for (row, score) in scores.iter().enumerate() {
            match score {
                None => nan_count += 1,
                Some(v) if v.is_nan() => nan_count += 1,
                Some(v) if v.is_infinite() => {
                    return Err(StageError::bad_input(name, format!("row {row}: {column} is {v}")));
                }
                Some(v) => values.push(v),
            }
        }
        if values.is_empty() {
            return Err(StageError::bad_input(
                name,
                format!(
                    "series `{name}` is empty: {} rows, {nan_count} of them NaN or null",
                    scores.len()
                ),
            ));
        }
        Ok(Self { name: name.to_string(), values, nan_count })
    }

    /// The smallest and largest value (the series is never empty).
    pub fn min_max(&self) -> (f64, f64) {
        self.values
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)))
    }

    /// The arithmetic mean, summed in row order.
    pub fn mean(&self) -> f64 {
        self.values.iter().sum::<f64>() / self.values.len() as f64
    }
}

/// Every connected series (its `column`): first those named in `order`, in that order, then the
/// others in name order. A name in `order` that is not connected is an error (most likely a typo).
pub(crate) fn read_series(
    ctx: &Context,
    order: &[String],
    column: &str,
) -> Result<Vec<Series>, StageError> {
    let connected: Vec<(&str, &Artifact)> = ctx.inputs().collect();
    if connected.is_empty() {
        return Err(StageError::failed("no series connected: connect at least one scores table"));
    }
    let mut names: Vec<&str> = Vec::with_capacity(connected.len());
    for wanted in order {
        if !connected.iter().any(|(name, _)| name == wanted) {
            let all: Vec<_> = connected.iter().map(|(name, _)| *name).collect();
            return Err(StageError::failed(format!(
                "`order` names series `{wanted}`, which is not connected (connected: {})",
                all.join(", ")
            )));
        }
        if !names.contains(&wanted.as_str()) {
            names.push(wanted.as_str());
        }
    }
    for &(name, _) in &connected {
        if !names.contains(&name) {
            names.push(name);
        }
    }
    names
        .into_iter()
        .map(|name| {
            let artifact = connected.iter().find(|(n, _)| *n == name).map(|(_, a)| *a);
            match artifact {
                Some(a) => Series::from_column(name, a, column),
                None => Err(StageError::MissingInput(name.to_string())),
            }
        })
        .collect()
}

/// Equal-width bins over `[lo, hi]`, as `numpy.histogram` makes them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Bins {
    pub lo: f64,
    pub hi: f64,
    pub count: usize,
}

impl Bins {
    /// Bins over a given range (`lo < hi`, both finite, `count ≥ 1`: the callers validate).
    pub fn new(lo: f64, hi: f64, count: usize) -> Self {
        Self { lo, hi, count }
    }

    /// Bins spanning `[min, max]`, widened by 0.5 on each side when `min == max`.
    pub fn spanning(min: f64, max: f64, count: usize) -> Self {
        if min == max {
            Self::new(min - 0.5, max + 0.5, count)
        } else {
            Self::new(min, max, count)
        }
    }

    /// Edge `i` of `0..=count`.
    pub fn edge(&self, i: usize) -> f64 {
        if i >= self.count {
            self.hi
        } else {
            self.lo + i as f64 * ((self.hi - self.lo) / self.count as f64)
        }
    }

    /// The center of bin `i`.
    pub fn center(&self, i: usize) -> f64 {
        0.5 * (self.edge(i) + self.edge(i + 1))
    }

    /// The bin holding `v`, or `None` outside `[lo, hi]`. Computed as numpy does: the scaled
    /// position, then corrected against the edges so that a value on an edge goes to the bin
    /// that starts there.
    pub fn index(&self, v: f64) -> Option<usize> {
        if !(self.lo..=self.hi).contains(&v) {
            return None;
        }
        let norm = self.count as f64 / (self.hi - self.lo);
        let mut i = (((v - self.lo) * norm) as usize).min(self.count - 1);
        if i > 0 && v < self.edge(i) {
            i -= 1;
        }
        if i + 1 < self.count && v >= self.edge(i + 1) {
            i += 1;
        }
        Some(i)
    }

    /// How many of `values` fall in each bin.
    pub fn counts(&self, values: &[f64]) -> Vec<u64> {
        let mut counts = vec![0; self.count];
        for &v in values {
            if let Some(i) = self.index(v) {
                counts[i] += 1;
            }
        }
        counts
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use arrow::array::{Float32Array, UInt32Array};
    use arrow::datatypes::{Field, Schema};
    use arrow::record_batch::RecordBatch;
    use std::sync::Arc;

    /// A scores table (`id`, `score`) holding `values`.
    pub(crate) fn scores(values: &[f64]) -> Artifact {
        let ids = UInt32Array::from_iter_values(0..values.len() as u32);
        let schema = Schema::new(vec![
            Field::new("id", DataType::UInt32, false),
            Field::new("score", DataType::Float64, true),
        ]);
        let batch = RecordBatch::try_new(
            Arc::new(schema),
            vec![Arc::new(ids), Arc::new(Float64Array::from(values.to_vec()))],
        )
        .unwrap();
        Artifact::Table(batch)
    }

    fn error(result: Result<impl std::fmt::Debug, StageError>) -> String {
        result.unwrap_err().to_string()
    }

    #[test]
    fn nan_and_null_are_dropped_and_counted() {
        let schema = Schema::new(vec![Field::new("score", DataType::Float64, true)]);
        let column = Float64Array::from(vec![Some(1.0), None, Some(f64::NAN), Some(2.0)]);
        let batch = RecordBatch::try_new(Arc::new(schema), vec![Arc::new(column)]).unwrap();
        let s = Series::from_artifact("a", &Artifact::Table(batch)).unwrap();
        assert_eq!(s.values, vec![1.0, 2.0]);
        assert_eq!(s.nan_count, 2);
    }

    #[test]
    fn bad_tables_name_the_series() {
        let e = error(Series::from_artifact("pg", &scores(&[f64::NAN, f64::NAN])));
        assert_eq!(e, "input `pg`: series `pg` is empty: 2 rows, 2 of them NaN or null");
        let e = error(Series::from_artifact("pg", &scores(&[])));
        assert!(e.contains("series `pg` is empty: 0 rows"), "{e}");
        let e = error(Series::from_artifact("pg", &scores(&[1.0, f64::INFINITY])));
        assert_eq!(e, "input `pg`: row 1: score is inf");
        let e = error(Series::from_artifact("pg", &Artifact::File(vec![1, 2])));
        assert_eq!(e, "input `pg`: expected a scores table, got a file");

        let schema = Schema::new(vec![Field::new("score", DataType::Float32, false)]);
        let batch = RecordBatch::try_new(
            Arc::new(schema),
            vec![Arc::new(Float32Array::from(vec![1.0f32]))],
        )
        .unwrap();
        let e = error(Series::from_artifact("x", &Artifact::Table(batch)));
        assert_eq!(
            e,
            "input `x`: column `score` is Float32, expected Float64 (or an integer type)"
        );

        let schema = Schema::new(vec![Field::new("id", DataType::UInt32, false)]);
        let batch =
            RecordBatch::try_new(Arc::new(schema), vec![Arc::new(UInt32Array::from(vec![1u32]))])
                .unwrap();
        let e = error(Series::from_artifact("x", &Artifact::Table(batch)));
        assert_eq!(e, "input `x`: no `score` column (columns: id)");
    }

    /// An integer column (the `components` stage's `voids`) reads as float64, nulls counted.
    #[test]
    fn another_column_reads_integers_as_floats() {
        let schema = Schema::new(vec![
            Field::new("score", DataType::Float64, false),
            Field::new("voids", DataType::UInt32, true),
        ]);
        let batch = RecordBatch::try_new(
            Arc::new(schema),
            vec![
                Arc::new(Float64Array::from(vec![5.0, 6.0, 7.0])),
                Arc::new(UInt32Array::from(vec![Some(3), None, Some(4_000_000_000)])),
            ],
        )
        .unwrap();
        let s = Series::from_column("pg", &Artifact::Table(batch.clone()), "voids").unwrap();
        assert_eq!((s.values, s.nan_count), (vec![3.0, 4e9], 1));
        let e = error(Series::from_column("pg", &Artifact::Table(batch), "solids"));
        assert_eq!(e, "input `pg`: no `solids` column (columns: score, voids)");
    }

    #[test]
    fn order_puts_named_series_first_then_the_rest_by_name() {
        let ctx = Context::for_test(
            [("c", 3.0), ("a", 1.0), ("b", 2.0)].map(|(n, v)| (n.to_string(), scores(&[v]))),
            0,
        );
        let names = |order: &[&str]| -> Vec<String> {
            let order: Vec<String> = order.iter().map(|s| s.to_string()).collect();
            read_series(&ctx, &order, "score").unwrap().into_iter().map(|s| s.name).collect()
        };
        assert_eq!(names(&[]), ["a", "b", "c"]);
        assert_eq!(names(&["c"]), ["c", "a", "b"]);
        assert_eq!(names(&["b", "c", "a"]), ["b", "c", "a"]);
        let e = error(read_series(&ctx, &["d".to_string()], "score"));
        assert_eq!(e, "`order` names series `d`, which is not connected (connected: a, b, c)");
        let e = error(read_series(&Context::for_test([], 0), &[], "score"));
        assert!(e.starts_with("no series connected"), "{e}");
    }

    #[test]
    fn bins_are_half_open_except_the_last() {
        let b = Bins::new(0.0, 1.0, 4);
        assert_eq!((0..=4).map(|i| b.edge(i)).collect::<Vec<_>>(), [0.0, 0.25, 0.5, 0.75, 1.0]);
        assert_eq!(b.index(0.0), Some(0));
        assert_eq!(b.index(0.25), Some(1));
        assert_eq!(b.index(0.2499), Some(0));
        assert_eq!(b.index(0.75), Some(3));
        assert_eq!(b.index(1.0), Some(3));
        assert_eq!(b.index(-0.01), None);
        assert_eq!(b.index(1.01), None);
        assert_eq!(b.counts(&[0.0, 0.1, 0.3, 1.0, 1.0, 2.0]), [2, 1, 0, 2]);
        assert_eq!(b.center(1), 0.375);
    }

    #[test]
    fn a_constant_series_gets_a_unit_wide_range() {
        let b = Bins::spanning(3.0, 3.0, 2);
        assert_eq!((b.lo, b.hi), (2.5, 3.5));
        assert_eq!(b.counts(&[3.0, 3.0]), [0, 2]);
    }

    /// Edges that are not exact in binary: the index must agree with the edges themselves.
    #[test]
    fn values_on_inexact_edges_go_to_the_bin_that_starts_there() {
        let b = Bins::new(0.1, 0.7, 6);
        for i in 0..6 {
            let e = b.edge(i);
            assert_eq!(b.index(e), Some(i), "edge {i} = {e}");
            let below = f64::from_bits(e.to_bits() - 1);
            if i > 0 {
                assert_eq!(b.index(below), Some(i - 1), "just below edge {i}");
            }
        }
    }
}
