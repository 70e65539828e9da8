//! The one reader of `list<fixed_size_list<T, 3>>` (or `list<list<T>>` of threes) columns (mesh vertices and faces, contact
//! points and normals): the offset arithmetic lives here once, right for sliced arrays.
//!
//! A sliced `ListArray` keeps its whole child and slices only its offsets, so a row's elements
//! are `offsets[row]..offsets[row + 1]` of the child as it is; a `FixedSizeListArray` is sliced
//! together with its values (arrow-rs slices the values buffer and reports offset 0), so
//! element `i` is values `3·i..3·i + 3` of its `values()`, with no offset to add.

use arrow::array::{Array, ArrayRef, AsArray, FixedSizeListArray, ListArray, PrimitiveArray};
use arrow::datatypes::{ArrowPrimitiveType, DataType};

/// A `list<fixed_size_list<T, 3>>` column, checked once for its types. A `list<list<T>>` whose
/// inner lists all hold three values (what tools without fixed-size lists write, DuckDB among
/// them) reads the same; `large_list` arrives as `list` (the engine reads it so).
pub(crate) struct Triples<'a, T: ArrowPrimitiveType> {
    list: &'a ListArray,
    flat: &'a PrimitiveArray<T>,
    inner: Inner<'a>,
}

enum Inner<'a> {
    Fixed(&'a FixedSizeListArray),
    /// Inner lists of any length, checked for three values each when a row is read.
    List(&'a ListArray),
}

impl<'a, T: ArrowPrimitiveType> Triples<'a, T> {
    /// `None` when `array` is not a list of triples of `T`.
    pub(crate) fn new(array: &'a ArrayRef) -> Option<Self> {
        let list = array.as_list_opt::<i32>()?;
        let (inner, values) = match list.values().data_type() {
            DataType::FixedSizeList(_, 3) => {
                let inner = list.values().as_fixed_size_list();
                (Inner::Fixed(inner), inner.values())
            }
            DataType::List(_) => {
                let inner = list.values().as_list::<i32>();
                (Inner::List(inner), inner.values())
            }
            _ => return None,
        };
        let flat = values.as_primitive_opt::<T>()?;
        Some(Self { list, flat, inner })
    }

    /// The flat values of one row (three per element), or why they cannot be read.
    pub(crate) fn row(&self, row: usize) -> Result<&'a [T::Native], String> {
        if self.list.is_null(row) {
            return Err("null list".into());
        }
        let offsets = self.list.value_offsets();
        let (start, end) = (offsets[row] as usize, offsets[row + 1] as usize);
        let (lo, hi) = match self.inner {
            Inner::Fixed(inner) => {
                let nulls = inner.null_count() > 0;
                if let Some(i) = (start..end).filter(|_| nulls).find(|&i| inner.is_null(i)) {
                    return Err(format!("null element {}", i - start));
                }
                // A fixed-size list's values are sliced with it: element i starts at value 3·i.
                (start * 3, end * 3)
            }
            Inner::List(inner) => {
                let inner_offsets = inner.value_offsets();
                for i in start..end {
                    if inner.is_null(i) {
                        return Err(format!("null element {}", i - start));
                    }
                    let len = inner_offsets[i + 1] - inner_offsets[i];
                    if len != 3 {
                        return Err(format!("element {} holds {len} values, not 3", i - start));
                    }
                }
                (inner_offsets[start] as usize, inner_offsets[end] as usize)
            }
        };
        let nulls = self.flat.null_count() > 0;
        if let Some(i) = (lo..hi).filter(|_| nulls).find(|&i| self.flat.is_null(i)) {
            return Err(format!("null coordinate in element {}", (i - lo) / 3));
        }
        Ok(&self.flat.values()[lo..hi])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::{Float64Array, ListArray};
    use arrow::buffer::OffsetBuffer;
    use arrow::datatypes::{DataType, Field, Float64Type};
    use std::sync::Arc;

    /// Rows of `[k, k+0.5, k+0.25]` triples: row r holds r + 1 of them.
    fn column(rows: usize) -> ArrayRef {
        let mut values = Vec::new();
        let mut lengths = Vec::new();
        let mut k = 0.0;
        for r in 0..rows {
            for _ in 0..=r {
                values.extend([k, k + 0.5, k + 0.25]);
                k += 1.0;
            }
            lengths.push(r + 1);
        }
        let item = Arc::new(Field::new("item", DataType::Float64, false));
        let inner = FixedSizeListArray::try_new(
            item.clone(),
            3,
            Arc::new(Float64Array::from(values)),
            None,
        )
        .unwrap();
        let field = Arc::new(Field::new("item", inner.data_type().clone(), false));
        let list =
            ListArray::try_new(field, OffsetBuffer::from_lengths(lengths), Arc::new(inner), None)
                .unwrap();
        Arc::new(list)
    }

    fn rows(array: &ArrayRef) -> Vec<Vec<f64>> {
        let t = Triples::<Float64Type>::new(array).unwrap();
        (0..array.len()).map(|r| t.row(r).unwrap().to_vec()).collect()
    }

    #[test]
    fn a_sliced_list_reads_the_rows_it_shows() {
        let whole = column(4);
        let all = rows(&whole);
        assert_eq!(all[1], [1.0, 1.5, 1.25, 2.0, 2.5, 2.25]);
        assert_eq!(rows(&whole.slice(1, 2)), all[1..3]);
        assert_eq!(rows(&whole.slice(3, 1)), all[3..4]);
    }

    #[test]
    fn a_list_over_a_sliced_child_reads_from_the_slice() {
        // The child itself sliced (elements 1..4), under fresh offsets 0, 1, 3.
        let whole = column(3);
        let inner = whole.as_list::<i32>().values().as_fixed_size_list().slice(1, 3);
        let field = Arc::new(Field::new("item", inner.data_type().clone(), false));
        let list: ArrayRef = Arc::new(
            ListArray::try_new(field, OffsetBuffer::from_lengths([1, 2]), Arc::new(inner), None)
                .unwrap(),
        );
        assert_eq!(rows(&list), [vec![1.0, 1.5, 1.25], vec![2.0, 2.5, 2.25, 3.0, 3.5, 3.25]]);
    }

    #[test]
    fn other_types_are_refused() {
        let flat: ArrayRef = Arc::new(Float64Array::from(vec![1.0]));
        assert!(Triples::<Float64Type>::new(&flat).is_none());
        assert!(Triples::<arrow::datatypes::Float32Type>::new(&column(1)).is_none());
    }
}
