//! The `contacts` artifact: sets of contacts with inward normals, one set per row.
//!
//! | column | type | content |
//! |---|---|---|
//! | `id` | `uint32` | contact-set id |
//! | `contacts` | `list<fixed_size_list<float64, 3>>` | contact points |
//! | `normals` | `list<fixed_size_list<float64, 3>>` | inward normals, one per contact (normalized on reading) |
//! | `normal_force` (optional) | `list<float64>` | normal force magnitude per contact, default 1 |
//! | `com` (optional) | `fixed_size_list<float64, 3>` | center of mass, default the origin |
//!
//! Reading validates every row (equal lengths, finite values, nonzero normals, forces ≥ 0);
//! errors name the row and id.

use std::sync::Arc;

use arrow::array::UInt32Array;
use arrow::array::{Array, ArrayRef, AsArray, FixedSizeListArray, Float64Array, ListArray};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{DataType, Field, Float64Type, Schema, UInt32Type};
use arrow::record_batch::RecordBatch;
use nalgebra::Vector3;

use super::triples::Triples;

/// One row of a contacts table.
#[derive(Clone, Debug, PartialEq)]
pub struct ContactSet {
    pub id: u32,
    pub contacts: Vec<Vector3<f64>>,
    /// Inward unit normals.
    pub normals: Vec<Vector3<f64>>,
    pub normal_forces: Vec<f64>,
    pub com: Vector3<f64>,
}

/// Why a table is not a valid contacts artifact.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ContactsError {
    #[error("missing column `{0}`")]
    MissingColumn(&'static str),
    #[error("column `{column}` has type {found}, expected {expected}")]
    WrongType { column: &'static str, found: String, expected: &'static str },
    #[error("row {row} (id {id}): {message}")]
    Row { row: usize, id: u32, message: String },
}

/// The type of a `list<fixed_size_list<float64, 3>>` column.
pub fn points_type() -> DataType {
    DataType::List(Arc::new(Field::new_list_field(triple_type(), false)))
}

fn triple_type() -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new_list_field(DataType::Float64, false)), 3)
}

/// A `list<fixed_size_list<float64, 3>>` column with one list per row.
pub fn points_column(rows: &[&[Vector3<f64>]]) -> ArrayRef {
    let flat: Vec<f64> = rows.iter().flat_map(|r| r.iter().flat_map(|v| [v.x, v.y, v.z])).collect();
    let triples = FixedSizeListArray::try_new(
        Arc::new(Field::new_list_field(DataType::Float64, false)),
        3,
        Arc::new(Float64Array::from(flat)),
        None,
    )
    .expect("values come in threes: this is a bug in pipeline");
    let offsets = OffsetBuffer::from_lengths(rows.iter().map(|r| r.len()));
    Arc::new(
        ListArray::try_new(
            Arc::new(Field::new_list_field(triple_type(), false)),
            offsets,
            Arc::new(triples),
            None,
        )
        .expect("offsets match values: this is a bug in pipeline"),
    )
}

/// The Arrow table of `sets`, with the optional columns written out.
pub fn to_table(sets: &[ContactSet]) -> RecordBatch {
    let ids = UInt32Array::from(sets.iter().map(|s| s.id).collect::<Vec<_>>());
    let contacts: Vec<&[Vector3<f64>]> = sets.iter().map(|s| s.contacts.as_slice()).collect();
    let normals: Vec<&[Vector3<f64>]> = sets.iter().map(|s| s.normals.as_slice()).collect();
    let forces = ListArray::try_new(
        Arc::new(Field::new_list_field(DataType::Float64, false)),
        OffsetBuffer::from_lengths(sets.iter().map(|s| s.normal_forces.len())),
        Arc::new(Float64Array::from(
            sets.iter().flat_map(|s| s.normal_forces.iter().copied()).collect::<Vec<_>>(),
        )),
        None,
    )
    .expect("offsets match values: this is a bug in pipeline");
    let com = FixedSizeListArray::try_new(
        Arc::new(Field::new_list_field(DataType::Float64, false)),
        3,
        Arc::new(Float64Array::from(
            sets.iter().flat_map(|s| [s.com.x, s.com.y, s.com.z]).collect::<Vec<_>>(),
        )),
        None,
    )
    .expect("values come in threes: this is a bug in pipeline");
    let fields = vec![
        Field::new("id", DataType::UInt32, false),
        Field::new("contacts", points_type(), false),
        Field::new("normals", points_type(), false),
        Field::new("normal_force", forces.data_type().clone(), false),
        Field::new("com", triple_type(), false),
    ];
    let columns: Vec<ArrayRef> = vec![
        Arc::new(ids),
        points_column(&contacts),
        points_column(&normals),
        Arc::new(forces),
        Arc::new(com),
    ];
    RecordBatch::try_new(Arc::new(Schema::new(fields)), columns)
        .expect("consistent columns: this is a bug in pipeline")
}

/// Read and validate a contacts table.
pub fn from_table(batch: &RecordBatch) -> Result<Vec<ContactSet>, ContactsError> {
    let ids = batch.column_by_name("id").ok_or(ContactsError::MissingColumn("id"))?;
    let ids = ids.as_primitive_opt::<UInt32Type>().ok_or_else(|| ContactsError::WrongType {
        column: "id",
        found: ids.data_type().to_string(),
        expected: "UInt32",
    })?;
    let contacts = PointLists::new(batch, "contacts")?;
    let normals = PointLists::new(batch, "normals")?;
    let forces = match batch.column_by_name("normal_force") {
        None => None,
        Some(a) => Some(float_lists(a)?),
    };
    let com = match batch.column_by_name("com") {
        None => None,
        Some(a) => Some(com_column(a)?),
    };
    let mut out = Vec::with_capacity(batch.num_rows());
    for row in 0..batch.num_rows() {
        let id = if ids.is_null(row) { 0 } else { ids.value(row) };
        let fail = |message: String| ContactsError::Row { row, id, message };
        if ids.is_null(row) {
            return Err(fail("id is null".into()));
        }
        let points = contacts.row(row).map_err(|m| fail(format!("contacts: {m}")))?;
        let mut dirs = normals.row(row).map_err(|m| fail(format!("normals: {m}")))?;
        if points.len() != dirs.len() {
            return Err(fail(format!("{} contacts but {} normals", points.len(), dirs.len())));
        }
        if points.is_empty() {
            return Err(fail("no contacts".into()));
        }
        for (i, n) in dirs.iter_mut().enumerate() {
            let len = n.norm();
            if len.is_nan() || len <= 1e-12 {
                return Err(fail(format!("normal {i} has zero length")));
            }
            *n /= len;
        }
        let normal_forces = match &forces {
            None => vec![1.0; points.len()],
            Some((list, values)) => {
                if list.is_null(row) {
                    return Err(fail("normal_force: null list".into()));
                }
                let offsets = list.value_offsets();
                let (lo, hi) = (offsets[row] as usize, offsets[row + 1] as usize);
                if (lo..hi).any(|i| values.is_null(i)) {
                    return Err(fail("normal_force: null value".into()));
                }
                let f = values.values()[lo..hi].to_vec();
                if f.len() != points.len() {
                    return Err(fail(format!(
                        "{} contacts but {} normal forces",
                        points.len(),
                        f.len()
                    )));
                }
                if let Some(i) = f.iter().position(|x| !(x.is_finite() && *x >= 0.0)) {
                    return Err(fail(format!(
                        "normal force {i} is {} (must be finite, ≥ 0)",
                        f[i]
                    )));
                }
                f
            }
        };
        let com = match &com {
            None => Vector3::zeros(),
            Some((array, values)) => {
                if array.is_null(row) {
                    return Err(fail("com is null".into()));
                }
                // A sliced fixed-size list slices its values: row r is values 3r..3r + 3.
                let base = row * 3;
                if (base..base + 3).any(|i| values.is_null(i)) {
                    return Err(fail("com: null coordinate".into()));
                }
                let v = &values.values()[base..base + 3];
                Vector3::new(v[0], v[1], v[2])
            }
        };
        if !com.iter().all(|x| x.is_finite()) {
            return Err(fail("com is not finite".into()));
        }
        out.push(ContactSet { id, contacts: points, normals: dirs, normal_forces, com });
    }
    Ok(out)
}

fn wrong(column: &'static str, array: &ArrayRef, expected: &'static str) -> ContactsError {
    ContactsError::WrongType { column, found: array.data_type().to_string(), expected }
}

fn float_lists(array: &ArrayRef) -> Result<(&ListArray, &Float64Array), ContactsError> {
    const EXPECTED: &str = "List(Float64)";
    let list = array.as_list_opt::<i32>().ok_or_else(|| wrong("normal_force", array, EXPECTED))?;
    let values = list
        .values()
        .as_primitive_opt::<Float64Type>()
        .ok_or_else(|| wrong("normal_force", array, EXPECTED))?;
    Ok((list, values))
}

fn com_column(array: &ArrayRef) -> Result<(&FixedSizeListArray, &Float64Array), ContactsError> {
    const EXPECTED: &str = "FixedSizeList(3 x Float64)";
    let fixed = array.as_fixed_size_list_opt().ok_or_else(|| wrong("com", array, EXPECTED))?;
    if fixed.value_length() != 3 {
        return Err(wrong("com", array, EXPECTED));
    }
    let values = fixed
        .values()
        .as_primitive_opt::<Float64Type>()
        .ok_or_else(|| wrong("com", array, EXPECTED))?;
    Ok((fixed, values))
}

/// A `list<fixed_size_list<float64, 3>>` column of points, read through the shared reader.
struct PointLists<'a>(Triples<'a, Float64Type>);

impl<'a> PointLists<'a> {
    fn new(batch: &'a RecordBatch, name: &'static str) -> Result<Self, ContactsError> {
        const EXPECTED: &str = "List(FixedSizeList(3 x Float64))";
        let array = batch.column_by_name(name).ok_or(ContactsError::MissingColumn(name))?;
        Triples::new(array).map(PointLists).ok_or_else(|| wrong(name, array, EXPECTED))
    }

    fn row(&self, row: usize) -> Result<Vec<Vector3<f64>>, String> {
        let points: Vec<Vector3<f64>> =
            self.0.row(row)?.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect();
        if let Some(i) = points.iter().position(|p| !p.iter().all(|x| x.is_finite())) {
            return Err(format!("point {i} is not finite"));
        }
        Ok(points)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(id: u32) -> ContactSet {
        ContactSet {
            id,
            contacts: vec![Vector3::new(0.0, 0.0, -0.02), Vector3::new(0.0, 0.0, 0.02)],
            normals: vec![Vector3::z(), -Vector3::z()],
            normal_forces: vec![1.0, 0.5],
            com: Vector3::new(0.001, 0.0, 0.0),
        }
    }

    #[test]
    fn round_trips() {
        let sets = vec![set(1), set(7)];
        assert_eq!(from_table(&to_table(&sets)).unwrap(), sets);
    }

    #[test]
    fn sliced_tables_read_the_right_rows() {
        let sets = vec![set(1), set(7), set(9)];
        let table = to_table(&sets);
        assert_eq!(from_table(&table.slice(1, 2)).unwrap(), sets[1..]);
        assert_eq!(from_table(&table.slice(2, 1)).unwrap(), sets[2..]);
        let mut moved = set(11);
        moved.com = Vector3::new(0.5, -0.25, 2.0);
        let table = to_table(&[set(10), moved.clone()]);
        assert_eq!(from_table(&table.slice(1, 1)).unwrap(), vec![moved]);
    }

    #[test]
    fn optional_columns_default() {
        let full = to_table(&[set(2)]);
        let minimal = full.project(&[0, 1, 2]).unwrap();
        let read = from_table(&minimal).unwrap();
        assert_eq!(read[0].normal_forces, vec![1.0, 1.0]);
        assert_eq!(read[0].com, Vector3::zeros());
    }

    #[test]
    fn bad_rows_are_named() {
        let mut short = set(4);
        short.normals.pop();
        let err = from_table(&to_table(&[set(3), short])).unwrap_err();
        assert_eq!(err.to_string(), "row 1 (id 4): 2 contacts but 1 normals");
        let mut zero = set(5);
        zero.normals[1] = Vector3::zeros();
        let err = from_table(&to_table(&[zero])).unwrap_err();
        assert_eq!(err.to_string(), "row 0 (id 5): normal 1 has zero length");
        let mut forces = set(6);
        forces.normal_forces = vec![1.0];
        let err = from_table(&to_table(&[forces])).unwrap_err();
        assert_eq!(err.to_string(), "row 0 (id 6): 2 contacts but 1 normal forces");
        let mut nan = set(8);
        nan.contacts[0].x = f64::NAN;
        let err = from_table(&to_table(&[nan])).unwrap_err();
        assert_eq!(err.to_string(), "row 0 (id 8): contacts: point 0 is not finite");
    }
}
