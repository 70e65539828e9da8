//! A table as the report shows it: its schema, row count, first rows and per-column
//! statistics (numbers: min, max, mean, standard deviation; booleans: how many true; text:
//! distinct values and lengths; binary and lists: lengths).

use std::collections::HashSet;

use arrow::array::{Array, ArrayRef, BooleanArray, Float64Array, StringArray};
use arrow::compute::cast;
use arrow::datatypes::DataType;
use arrow::record_batch::RecordBatch;
use arrow::util::display::{ArrayFormatter, FormatOptions};

/// Longest cell text shown, in characters.
const CELL_CHARS: usize = 48;

/// What the report shows of one table.
#[derive(Clone, Debug, PartialEq)]
pub struct TableSummary {
    pub rows: usize,
    pub columns: Vec<ColumnSummary>,
    /// The first rows, formatted, one string per column.
    pub head: Vec<Vec<String>>,
    /// The schema's key-value metadata.
    pub metadata: Vec<(String, String)>,
}

/// One column.
#[derive(Clone, Debug, PartialEq)]
pub struct ColumnSummary {
    pub name: String,
    pub ty: String,
    pub nullable: bool,
    pub nulls: usize,
    pub stats: Stats,
}

/// Per-column statistics over the non-null values.
#[derive(Clone, Debug, PartialEq)]
pub enum Stats {
    /// Finite values only; `nan` counts the NaN and infinite ones. `std` is the sample standard
    /// deviation (n − 1), absent below two values.
    Numeric {
        count: usize,
        min: f64,
        max: f64,
        mean: f64,
        std: Option<f64>,
        nan: usize,
    },
    Boolean {
        trues: usize,
        falses: usize,
    },
    Text {
        distinct: usize,
        min_len: usize,
        max_len: usize,
    },
    /// Binary values and lists: their lengths (bytes or elements).
    Lengths {
        min: usize,
        max: usize,
        mean: f64,
    },
    /// No values, or a type without statistics.
    None,
}

impl TableSummary {
    /// The summary of `batch`, with its first `head_rows` rows.
    pub fn of(batch: &RecordBatch, head_rows: usize) -> TableSummary {
        let schema = batch.schema();
        let columns = schema
            .fields()
            .iter()
            .zip(batch.columns())
            .map(|(field, array)| ColumnSummary {
                name: field.name().clone(),
                ty: field.data_type().to_string(),
                nullable: field.is_nullable(),
                nulls: array.null_count(),
                stats: stats(array),
            })
            .collect();
        let shown = batch.num_rows().min(head_rows);
        let options = FormatOptions::default().with_null("null");
        let formatters: Vec<Option<ArrayFormatter<'_>>> =
            batch.columns().iter().map(|a| ArrayFormatter::try_new(a, &options).ok()).collect();
        let head = (0..shown)
            .map(|row| {
                formatters
                    .iter()
                    .zip(batch.columns())
                    .map(|(f, array)| cell(f.as_ref(), array, row))
                    .collect()
            })
            .collect();
        let mut metadata: Vec<(String, String)> =
            schema.metadata().iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        metadata.sort();
        TableSummary { rows: batch.num_rows(), columns, head, metadata }
    }
}

/// One cell as text: binary values by their length, long values cut.
fn cell(formatter: Option<&ArrayFormatter<'_>>, array: &ArrayRef, row: usize) -> String {
    if array.is_null(row) {
        return "null".to_string();
    }
    if let Some(len) = binary_len(array, row) {
        return format!("<{len} bytes>");
    }
    if let Some(text) = list_cell(array, row, true) {
        return cut(text);
    }
    if let Some(v) = float_at(array, row) {
        return float_cell(v);
    }
    let Some(f) = formatter else { return "?".to_string() };
    cut(f.value(row).to_string())
}

fn float_at(array: &ArrayRef, row: usize) -> Option<f64> {
    use arrow::array::Float32Array;
    let any = array.as_any();
    if let Some(a) = any.downcast_ref::<Float64Array>() {
        return Some(a.value(row));
    }
    any.downcast_ref::<Float32Array>().map(|a| f64::from(a.value(row)))
}

/// A float with at most six significant digits, in scientific notation when very small or
/// large.
pub fn float_cell(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let magnitude = v.abs().log10().floor();
    let trim = |s: String| -> String {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    };
    if !(-4.0..6.0).contains(&magnitude) {
        let s = format!("{v:.5e}");
        let (mantissa, exponent) = s.split_once('e').unwrap_or((&s, "0"));
        return format!("{}e{exponent}", trim(mantissa.to_string()));
    }
    let decimals = (5.0 - magnitude).max(0.0) as usize;
    trim(format!("{v:.decimals$}"))
}

fn cut(text: String) -> String {
    if text.chars().count() > CELL_CHARS {
        let cut: String = text.chars().take(CELL_CHARS - 1).collect();
        format!("{cut}…")
    } else {
        text
    }
}

/// A list value by its first elements and its length, without formatting the whole list (a
/// mesh's vertex list has thousands of points).
fn list_cell(array: &ArrayRef, row: usize, top: bool) -> Option<String> {
    use arrow::array::{FixedSizeListArray, LargeListArray, ListArray};
    let any = array.as_any();
    let items: ArrayRef = if let Some(a) = any.downcast_ref::<ListArray>() {
        a.value(row)
    } else if let Some(a) = any.downcast_ref::<LargeListArray>() {
        a.value(row)
    } else if let Some(a) = any.downcast_ref::<FixedSizeListArray>() {
        a.value(row)
    } else {
        return None;
    };
    const SHOWN: usize = 4;
    let head = items.slice(0, items.len().min(SHOWN));
    let options = FormatOptions::default().with_null("null");
    let parts: Vec<String> = match ArrayFormatter::try_new(&head, &options) {
        Ok(f) => (0..head.len())
            .map(|i| {
                if head.is_null(i) {
                    "null".to_string()
                } else if let Some(inner) = list_cell(&head, i, false) {
                    inner
                } else if let Some(v) = float_at(&head, i) {
                    float_cell(v)
                } else {
                    f.value(i).to_string()
                }
            })
            .collect(),
        Err(_) => vec!["?".to_string()],
    };
    if items.len() <= SHOWN {
        return Some(format!("[{}]", parts.join(", ")));
    }
    let count = if top { format!(" ({} items)", items.len()) } else { String::new() };
    Some(format!("[{}, …]{count}", parts.join(", ")))
}

fn binary_len(array: &ArrayRef, row: usize) -> Option<usize> {
    use arrow::array::{BinaryArray, FixedSizeBinaryArray, LargeBinaryArray};
    let any = array.as_any();
    if let Some(a) = any.downcast_ref::<BinaryArray>() {
        return Some(a.value_length(row) as usize);
    }
    if let Some(a) = any.downcast_ref::<LargeBinaryArray>() {
        return Some(a.value_length(row) as usize);
    }
    any.downcast_ref::<FixedSizeBinaryArray>().map(|a| a.value_length() as usize)
}

fn stats(array: &ArrayRef) -> Stats {
    let ty = array.data_type();
    if array.len() == array.null_count() {
        return Stats::None;
    }
    if let Some(b) = array.as_any().downcast_ref::<BooleanArray>() {
        let trues = b.true_count();
        return Stats::Boolean { trues, falses: b.len() - b.null_count() - trues };
    }
    if ty.is_numeric() {
        return numeric(array);
    }
    match ty {
        DataType::Utf8 | DataType::LargeUtf8 | DataType::Utf8View => text(array),
        DataType::Binary | DataType::LargeBinary | DataType::FixedSizeBinary(_) => lengths(
            (0..array.len()).filter(|&r| array.is_valid(r)).filter_map(|r| binary_len(array, r)),
        ),
        DataType::List(_) => {
            let a = array.as_any().downcast_ref::<arrow::array::ListArray>();
            let valid = |r: &usize| array.is_valid(*r);
            lengths(
                a.into_iter()
                    .flat_map(|a| (0..a.len()).filter(valid).map(|r| a.value_length(r) as usize)),
            )
        }
        DataType::LargeList(_) => {
            let a = array.as_any().downcast_ref::<arrow::array::LargeListArray>();
            let valid = |r: &usize| array.is_valid(*r);
            lengths(
                a.into_iter()
                    .flat_map(|a| (0..a.len()).filter(valid).map(|r| a.value_length(r) as usize)),
            )
        }
        DataType::FixedSizeList(_, n) => {
            let n = *n as usize;
            lengths((0..array.len()).filter(|&r| array.is_valid(r)).map(|_| n))
        }
        _ => Stats::None,
    }
}

fn numeric(array: &ArrayRef) -> Stats {
    let Ok(cast) = cast(array, &DataType::Float64) else { return Stats::None };
    let Some(values) = cast.as_any().downcast_ref::<Float64Array>() else { return Stats::None };
    let (mut count, mut nan, mut sum) = (0usize, 0usize, 0.0f64);
    let (mut min, mut max) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.iter().flatten() {
        if !v.is_finite() {
            nan += 1;
            continue;
        }
        count += 1;
        sum += v;
        min = min.min(v);
        max = max.max(v);
    }
    if count == 0 {
        return if nan > 0 {
            Stats::Numeric { count, min: f64::NAN, max: f64::NAN, mean: f64::NAN, std: None, nan }
        } else {
            Stats::None
        };
    }
    let mean = sum / count as f64;
    let std = (count > 1).then(|| {
        let squares: f64 = values
            .iter()
            .flatten()
            .filter(|v| v.is_finite())
            .map(|v| (v - mean) * (v - mean))
            .sum();
        (squares / (count - 1) as f64).sqrt()
    });
    Stats::Numeric { count, min, max, mean, std, nan }
}

fn text(array: &ArrayRef) -> Stats {
    let Ok(cast) = cast(array, &DataType::Utf8) else { return Stats::None };
    let Some(strings) = cast.as_any().downcast_ref::<StringArray>() else { return Stats::None };
    let mut distinct = HashSet::new();
    let (mut min_len, mut max_len) = (usize::MAX, 0);
    for s in strings.iter().flatten() {
        distinct.insert(s);
        let n = s.chars().count();
        min_len = min_len.min(n);
        max_len = max_len.max(n);
    }
    if distinct.is_empty() {
        return Stats::None;
    }
    Stats::Text { distinct: distinct.len(), min_len, max_len }
}

fn lengths(values: impl Iterator<Item = usize>) -> Stats {
    let (mut n, mut sum, mut min, mut max) = (0usize, 0usize, usize::MAX, 0usize);
    for v in values {
        n += 1;
        sum += v;
        min = min.min(v);
        max = max.max(v);
    }
    if n == 0 {
        return Stats::None;
    }
    Stats::Lengths { min, max, mean: sum as f64 / n as f64 }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use arrow::array::{BinaryArray, Int64Array, ListArray};
    use arrow::datatypes::{Field, Int32Type, Schema};

    use super::*;

    fn batch() -> RecordBatch {
        let schema = Schema::new(vec![
            Field::new("id", DataType::Int64, false),
            Field::new("score", DataType::Float64, true),
            Field::new("ok", DataType::Boolean, true),
            Field::new("name", DataType::Utf8, true),
            Field::new("bits", DataType::Binary, false),
            Field::new(
                "faces",
                DataType::List(Arc::new(Field::new_list_field(DataType::Int32, true))),
                true,
            ),
        ])
        .with_metadata(std::collections::HashMap::from([(
            "resolution".to_string(),
            "32".to_string(),
        )]));
        let faces = ListArray::from_iter_primitive::<Int32Type, _, _>(vec![
            Some(vec![Some(1), Some(2), Some(3)]),
            None,
            Some(vec![]),
            Some(vec![Some(4)]),
        ]);
        RecordBatch::try_new(
            Arc::new(schema),
            vec![
                Arc::new(Int64Array::from(vec![1, 2, 3, 4])),
                Arc::new(Float64Array::from(vec![Some(1.0), Some(f64::NAN), None, Some(3.0)])),
                Arc::new(BooleanArray::from(vec![Some(true), Some(false), None, Some(true)])),
                Arc::new(StringArray::from(vec![Some("cup"), Some("mug"), Some("cup"), None])),
                Arc::new(BinaryArray::from(vec![&b"abc"[..], b"", b"x", &[0u8; 4096][..]])),
                Arc::new(faces),
            ],
        )
        .unwrap()
    }

    #[test]
    fn statistics_match_hand_computed_values() {
        let s = TableSummary::of(&batch(), 3);
        assert_eq!(s.rows, 4);
        assert_eq!(s.metadata, [("resolution".to_string(), "32".to_string())]);
        let stats: Vec<&Stats> = s.columns.iter().map(|c| &c.stats).collect();
        // 1, 2, 3, 4: mean 2.5, sample variance (2.25 + 0.25 + 0.25 + 2.25) / 3.
        assert_eq!(
            stats[0],
            &Stats::Numeric {
                count: 4,
                min: 1.0,
                max: 4.0,
                mean: 2.5,
                std: Some((5.0f64 / 3.0).sqrt()),
                nan: 0
            }
        );
        // 1 and 3 (NaN counted apart, null left out): sample std √2.
        assert_eq!(
            stats[1],
            &Stats::Numeric {
                count: 2,
                min: 1.0,
                max: 3.0,
                mean: 2.0,
                std: Some(2f64.sqrt()),
                nan: 1
            }
        );
        assert_eq!(s.columns[1].nulls, 1);
        assert_eq!(stats[2], &Stats::Boolean { trues: 2, falses: 1 });
        assert_eq!(stats[3], &Stats::Text { distinct: 2, min_len: 3, max_len: 3 });
        assert_eq!(stats[4], &Stats::Lengths { min: 0, max: 4096, mean: 4100.0 / 4.0 });
        assert_eq!(stats[5], &Stats::Lengths { min: 0, max: 3, mean: 4.0 / 3.0 });
        assert_eq!(s.columns[5].ty, "List(Int32)");
    }

    #[test]
    fn the_head_shows_the_first_rows_with_binary_values_by_length() {
        let s = TableSummary::of(&batch(), 3);
        assert_eq!(s.head.len(), 3);
        assert_eq!(s.head[0], ["1", "1", "true", "cup", "<3 bytes>", "[1, 2, 3]"]);
        assert_eq!(s.head[1][5], "null");
        assert_eq!(s.head[2][5], "[]");
        assert_eq!(s.head[2][1], "null");
        assert_eq!(TableSummary::of(&batch(), 100).head.len(), 4);
        // A long value is cut.
        let long = RecordBatch::try_new(
            Arc::new(Schema::new(vec![Field::new("t", DataType::Utf8, false)])),
            vec![Arc::new(StringArray::from(vec!["x".repeat(500)]))],
        )
        .unwrap();
        let cell = &TableSummary::of(&long, 1).head[0][0];
        assert_eq!(cell.chars().count(), CELL_CHARS);
        assert!(cell.ends_with('…'));
        // A long list shows its first elements and its length.
        let list = ListArray::from_iter_primitive::<Int32Type, _, _>(vec![Some(
            (0..1000).map(Some).collect::<Vec<_>>(),
        )]);
        let field = Field::new("l", list.data_type().clone(), true);
        let t =
            RecordBatch::try_new(Arc::new(Schema::new(vec![field])), vec![Arc::new(list)]).unwrap();
        assert_eq!(TableSummary::of(&t, 1).head[0][0], "[0, 1, 2, 3, …] (1000 items)");
    }

    #[test]
    fn floats_show_six_significant_digits() {
        for (v, text) in [
            (0.00012391501576064823, "0.000123915"),
            (0.0043095357931325524, "0.00430954"),
            (7.680596368329073e-6, "7.6806e-6"),
            (29.298239, "29.2982"),
            (1000.0, "1000"),
            (-0.5, "-0.5"),
            (1234567.0, "1.23457e6"),
            (0.0, "0"),
        ] {
            assert_eq!(float_cell(v), text, "{v}");
        }
    }

    #[test]
    fn an_empty_table_has_no_statistics() {
        let s = TableSummary::of(&batch().slice(0, 0), 8);
        assert_eq!(s.rows, 0);
        assert!(s.head.is_empty());
        assert!(s.columns.iter().all(|c| c.stats == Stats::None));
    }
}
