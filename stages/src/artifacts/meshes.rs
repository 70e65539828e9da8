//! The `meshes` artifact: one indexed triangle mesh per row.
//!
//! | column | type | content |
//! |---|---|---|
//! | `id` | `uint32` | object id |
//! | `vertices` | `list<fixed_size_list<float32, 3>>` | vertex positions, finite |
//! | `faces` | `list<fixed_size_list<uint32, 3>>` | vertex indices of each triangle, in range |
//! | `name` (optional) | `utf8` | where the mesh came from, e.g. the file stem for `load_meshes` |
//!
//! Reading validates every row: indices in range, coordinates finite (except through
//! [`from_table_allowing_non_finite`], for consumers that score such meshes); errors name the row
//! and id.

use std::sync::Arc;

use arrow::array::{Array, ArrayRef, AsArray, FixedSizeListArray, Float32Array, ListArray};
use arrow::array::{StringArray, UInt32Array};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{DataType, Field, Float32Type, Schema, UInt32Type};
use arrow::record_batch::RecordBatch;
use engine::StageError;

use super::triples::Triples;
use geometry::Mesh;

/// Why a table is not a valid meshes artifact.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum MeshesError {
    #[error("missing column `{0}`")]
    MissingColumn(&'static str),
    #[error("column `{column}` has type {found}, expected {expected}")]
    WrongType { column: &'static str, found: String, expected: String },
    #[error("row {row} (id {id}): {message}")]
    Row { row: usize, id: u32, message: String },
}

impl MeshesError {
    /// The error as a stage reports it for the input `port`.
    pub fn at_port(self, port: &str) -> StageError {
        StageError::bad_input(port, self.to_string())
    }
}

/// The type of the `vertices` column.
pub fn vertices_type() -> DataType {
    list_of_triples(DataType::Float32)
}

/// The type of the `faces` column.
pub fn faces_type() -> DataType {
    list_of_triples(DataType::UInt32)
}

fn triple_type(item: DataType) -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new_list_field(item, false)), 3)
}

fn list_of_triples(item: DataType) -> DataType {
    DataType::List(Arc::new(Field::new_list_field(triple_type(item), false)))
}

/// The schema of a meshes table, with or without the `name` column.
pub fn schema(with_names: bool) -> arrow::datatypes::SchemaRef {
    let mut fields = vec![
        Field::new("id", DataType::UInt32, false),
        Field::new("vertices", vertices_type(), false),
        Field::new("faces", faces_type(), false),
    ];
    if with_names {
        fields.push(Field::new("name", DataType::Utf8, false));
    }
    Arc::new(Schema::new(fields))
}

/// The Arrow table of `meshes`, without a `name` column.
pub fn to_table(meshes: &[(u32, Mesh)]) -> RecordBatch {
    build(meshes, None)
}

/// The Arrow table of `meshes` with a `name` column (`names[i]` belongs to `meshes[i]`).
///
/// # Panics
/// When the lengths differ (a bug in the caller).
pub fn to_table_with_names(meshes: &[(u32, Mesh)], names: &[String]) -> RecordBatch {
    assert_eq!(meshes.len(), names.len(), "one name per mesh: this is a bug in pipeline");
    build(meshes, Some(names))
}

fn build(meshes: &[(u32, Mesh)], names: Option<&[String]>) -> RecordBatch {
    let ids = UInt32Array::from(meshes.iter().map(|(id, _)| *id).collect::<Vec<_>>());
    let vertices = list_column(
        DataType::Float32,
        meshes.iter().map(|(_, m)| m.vertices.len()),
        Arc::new(Float32Array::from(flat(meshes, |m| m.vertices.as_flattened()))),
    );
    let faces = list_column(
        DataType::UInt32,
        meshes.iter().map(|(_, m)| m.faces.len()),
        Arc::new(UInt32Array::from(flat(meshes, |m| m.faces.as_flattened()))),
    );
    let mut columns: Vec<ArrayRef> = vec![Arc::new(ids), vertices, faces];
    if let Some(names) = names {
        columns.push(Arc::new(StringArray::from_iter_values(names)));
    }
    RecordBatch::try_new(schema(names.is_some()), columns)
        .expect("consistent columns: this is a bug in pipeline")
}

/// The values of every mesh's `part`, one after the other.
fn flat<T: Copy>(meshes: &[(u32, Mesh)], part: impl Fn(&Mesh) -> &[T]) -> Vec<T> {
    let mut out = Vec::with_capacity(meshes.iter().map(|(_, m)| part(m).len()).sum());
    for (_, mesh) in meshes {
        out.extend_from_slice(part(mesh));
    }
    out
}

fn list_column(item: DataType, lengths: impl Iterator<Item = usize>, flat: ArrayRef) -> ArrayRef {
    let triples = FixedSizeListArray::try_new(
        Arc::new(Field::new_list_field(item.clone(), false)),
        3,
        flat,
        None,
    )
    .expect("flat values come in threes: this is a bug in pipeline");
    let offsets = OffsetBuffer::from_lengths(lengths);
    let field = Arc::new(Field::new_list_field(triple_type(item), false));
    Arc::new(
        ListArray::try_new(field, offsets, Arc::new(triples), None)
            .expect("offsets match values: this is a bug in pipeline"),
    )
}

/// Read and validate a meshes table.
pub fn from_table(batch: &RecordBatch) -> Result<Vec<(u32, Mesh)>, MeshesError> {
    read(batch, true)
}

/// Read a meshes table, validating everything but the finiteness of coordinates: for a consumer
/// that scores such a mesh itself (`grasp_quality` gives it 0 with a reason) instead of refusing
/// the whole table.
pub fn from_table_allowing_non_finite(
    batch: &RecordBatch,
) -> Result<Vec<(u32, Mesh)>, MeshesError> {
    read(batch, false)
}

fn read(batch: &RecordBatch, finite: bool) -> Result<Vec<(u32, Mesh)>, MeshesError> {
    let ids = column(batch, "id")?;
    let ids = ids.as_primitive_opt::<UInt32Type>().ok_or_else(|| wrong("id", ids, "UInt32"))?;
    let vertices = triples::<Float32Type>(batch, "vertices", "List(FixedSizeList(3 x Float32))")?;
    let faces = triples::<UInt32Type>(batch, "faces", "List(FixedSizeList(3 x UInt32))")?;
    let mut out = Vec::with_capacity(batch.num_rows());
    for row in 0..batch.num_rows() {
        if ids.is_null(row) {
            return Err(MeshesError::Row { row, id: 0, message: "id is null".into() });
        }
        let id = ids.value(row);
        let fail = |message: String| MeshesError::Row { row, id, message };
        let v = vertices.row(row).map_err(|m| fail(format!("vertices: {m}")))?;
        let f = faces.row(row).map_err(|m| fail(format!("faces: {m}")))?;
        let mesh =
            Mesh { vertices: v.as_chunks::<3>().0.to_vec(), faces: f.as_chunks::<3>().0.to_vec() };
        let non_finite = |p: &[f32; 3]| p.iter().any(|c| !c.is_finite());
        if let Some(i) = mesh.vertices.iter().position(non_finite).filter(|_| finite) {
            return Err(fail(format!("vertex {i} is not finite: {:?}", mesh.vertices[i])));
        }
        let count = mesh.vertices.len();
        if let Some(i) = mesh.faces.iter().position(|t| t.iter().any(|&k| k as usize >= count)) {
            return Err(fail(format!(
                "face {i} {:?} indexes past the {count} vertices",
                mesh.faces[i]
            )));
        }
        out.push((id, mesh));
    }
    Ok(out)
}

/// Write a meshes table as one file per mesh into `dir`, in `format` (`obj`, `ply` or `stl`),
/// named after the `name` column when there is one and the id otherwise: what
/// `pipeline export --mesh-format` does. Returns the paths written.
pub fn export_files(
    batch: &RecordBatch,
    dir: &std::path::Path,
    format: &str,
) -> Result<Vec<std::path::PathBuf>, String> {
    let format = geometry::export::Format::parse(format)
        .ok_or_else(|| format!("unknown mesh format `{format}`: expected obj, ply or stl"))?;
    let meshes = from_table(batch).map_err(|e| e.to_string())?;
    let names = names(batch);
    geometry::export::write_meshes(dir, format, &meshes, names.as_deref())
        .map_err(|e| e.to_string())
}

/// Whether `text` names a format [`export_files`] writes.
pub fn is_export_format(text: &str) -> bool {
    geometry::export::Format::parse(text).is_some()
}

/// The optional `name` column, when present and of type utf8.
pub fn names(batch: &RecordBatch) -> Option<Vec<String>> {
    let names = batch.column_by_name("name")?.as_string_opt::<i32>()?;
    Some((0..names.len()).map(|i| names.value(i).to_string()).collect())
}

fn column<'a>(batch: &'a RecordBatch, name: &'static str) -> Result<&'a ArrayRef, MeshesError> {
    batch.column_by_name(name).ok_or(MeshesError::MissingColumn(name))
}

fn wrong(column: &'static str, array: &ArrayRef, expected: &str) -> MeshesError {
    MeshesError::WrongType {
        column,
        found: array.data_type().to_string(),
        expected: expected.to_string(),
    }
}

fn triples<'a, T: arrow::datatypes::ArrowPrimitiveType>(
    batch: &'a RecordBatch,
    name: &'static str,
    expected: &str,
) -> Result<Triples<'a, T>, MeshesError> {
    let array = column(batch, name)?;
    Triples::new(array).ok_or_else(|| wrong(name, array, expected))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetrahedron(shift: f32) -> Mesh {
        Mesh {
            vertices: vec![
                [shift, 0.0, 0.0],
                [1.0 + shift, 0.0, 0.0],
                [shift, 1.0, 0.0],
                [shift, 0.0, 1.0],
            ],
            faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        }
    }

    fn sample() -> Vec<(u32, Mesh)> {
        vec![(3, tetrahedron(0.0)), (4, Mesh::default()), (7, tetrahedron(2.5))]
    }

    #[test]
    fn round_trips_with_and_without_names() {
        let meshes = sample();
        let table = to_table(&meshes);
        assert_eq!(table.schema().field(1).data_type(), &vertices_type());
        assert_eq!(from_table(&table).unwrap(), meshes);
        assert_eq!(names(&table), None);
        let named = ["a", "b", "c"].map(String::from);
        let table = to_table_with_names(&meshes, &named);
        assert_eq!(from_table(&table).unwrap(), meshes);
        assert_eq!(names(&table).unwrap(), named);
    }

    #[test]
    fn sliced_tables_read_the_right_rows() {
        let table = to_table(&sample()).slice(2, 1);
        assert_eq!(from_table(&table).unwrap(), vec![(7, tetrahedron(2.5))]);
    }

    #[test]
    fn out_of_range_index_names_the_row() {
        let mut meshes = sample();
        meshes[2].1.faces[1] = [0, 1, 4];
        let err = from_table(&to_table(&meshes)).unwrap_err();
        assert_eq!(err.to_string(), "row 2 (id 7): face 1 [0, 1, 4] indexes past the 4 vertices");
    }

    #[test]
    fn non_finite_coordinates_name_the_row() {
        let mut meshes = sample();
        meshes[0].1.vertices[2][1] = f32::NAN;
        let err = from_table(&to_table(&meshes)).unwrap_err();
        assert!(err.to_string().starts_with("row 0 (id 3): vertex 2 is not finite"), "{err}");
        meshes[0].1.vertices[2][1] = f32::INFINITY;
        assert!(from_table(&to_table(&meshes)).is_err());
    }

    #[test]
    fn wrong_schema_is_refused() {
        let table = to_table(&sample());
        let err = from_table(&table.project(&[0, 1]).unwrap()).unwrap_err();
        assert_eq!(err, MeshesError::MissingColumn("faces"));
        let swapped = RecordBatch::try_new(
            Arc::new(Schema::new(vec![
                Field::new("id", DataType::UInt32, false),
                Field::new("vertices", faces_type(), false),
                Field::new("faces", faces_type(), false),
            ])),
            vec![table.column(0).clone(), table.column(2).clone(), table.column(2).clone()],
        )
        .unwrap();
        let err = from_table(&swapped).unwrap_err();
        assert!(matches!(err, MeshesError::WrongType { column: "vertices", .. }), "{err}");
    }
}
