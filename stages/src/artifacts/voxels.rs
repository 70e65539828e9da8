//! The `voxels` artifact: one cubic grid per row, either binary occupancy (bit-packed) or
//! float densities (generator outputs), with the resolution in the schema metadata.
//!
//! | column | type | content |
//! |---|---|---|
//! | `id` | `uint32` | object id |
//! | `occupancy` | `fixed_size_binary(⌈n³/8⌉)` | bit `i` of the grid is bit `i % 8` (least significant first) of byte `i / 8`; voxel (x, y, z) is `i = x + n·(y + n·z)` |
//! | `density` | `fixed_size_list<float32, n³>` | same index order, finite values |
//!
//! A table holds exactly one of `occupancy` and `density`; the schema metadata key
//! `resolution` holds `n` in decimal.

use std::collections::HashMap;
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, FixedSizeBinaryArray, FixedSizeListArray, Float32Array};
use arrow::array::{AsArray, UInt32Array};
use arrow::buffer::Buffer;
use arrow::datatypes::{DataType, Field, Schema, UInt32Type};
use arrow::record_batch::RecordBatch;
use engine::StageError;
use geometry::Grid;

/// The schema metadata key holding the resolution.
pub const RESOLUTION_KEY: &str = "resolution";

/// The largest resolution a table may declare (1024³ voxels per row).
pub const MAX_RESOLUTION: usize = 1024;

/// A voxels artifact in memory. Every grid has the resolution `resolution`; an empty list is a
/// valid artifact that still knows its resolution.
#[derive(Clone, Debug, PartialEq)]
pub enum Voxels {
    /// Binary grids (the CSG prior, voxelized meshes).
    Occupancy { resolution: usize, grids: Vec<(u32, Grid<bool>)> },
    /// Float grids (generator samples).
    Density { resolution: usize, grids: Vec<(u32, Grid<f32>)> },
}

/// Why a table is not a valid voxels artifact, or why grids cannot form one.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum VoxelsError {
    #[error("missing column `{0}`")]
    MissingColumn(&'static str),
    #[error("a voxels table holds either `occupancy` or `density`, found both")]
    BothColumns,
    #[error("column `{column}` has type {found}, expected {expected}")]
    WrongType { column: &'static str, found: String, expected: String },
    #[error("schema metadata `resolution`: {0}")]
    Resolution(String),
    #[error("row {row}: {message}")]
    Row { row: usize, message: String },
}

impl VoxelsError {
    /// The error as a stage reports it for the input `port`.
    pub fn at_port(self, port: &str) -> StageError {
        StageError::bad_input(port, self.to_string())
    }
}

impl Voxels {
    /// The grid resolution `n`.
    pub fn resolution(&self) -> usize {
        match self {
            Voxels::Occupancy { resolution, .. } | Voxels::Density { resolution, .. } => {
                *resolution
            }
        }
    }

    /// The number of grids.
    pub fn len(&self) -> usize {
        match self {
            Voxels::Occupancy { grids, .. } => grids.len(),
            Voxels::Density { grids, .. } => grids.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The object ids in row order.
    pub fn ids(&self) -> Vec<u32> {
        match self {
            Voxels::Occupancy { grids, .. } => grids.iter().map(|(id, _)| *id).collect(),
            Voxels::Density { grids, .. } => grids.iter().map(|(id, _)| *id).collect(),
        }
    }

    /// Every grid as floats: occupancy becomes 0.0 / 1.0, densities stay as they are.
    pub fn into_density(self) -> Vec<(u32, Grid<f32>)> {
        match self {
            Voxels::Density { grids, .. } => grids,
            Voxels::Occupancy { grids, .. } => grids
                .into_iter()
                .map(|(id, g)| {
                    let n = g.resolution();
                    let data = g.as_slice().iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
                    (id, Grid::from_vec(n, data).expect("same length: this is a bug in pipeline"))
                })
                .collect(),
        }
    }

    /// Every grid as occupancy: densities become `value > level`, occupancy stays as it is.
    pub fn into_occupancy(self, level: f32) -> Vec<(u32, Grid<bool>)> {
        match self {
            Voxels::Occupancy { grids, .. } => grids,
            Voxels::Density { grids, .. } => grids
                .into_iter()
                .map(|(id, g)| {
                    let n = g.resolution();
                    let data = g.as_slice().iter().map(|&v| v > level).collect();
                    (id, Grid::from_vec(n, data).expect("same length: this is a bug in pipeline"))
                })
                .collect(),
        }
    }

    /// The Arrow table. Fails when a grid's resolution differs from `resolution` (names the row).
    pub fn to_table(&self) -> Result<RecordBatch, VoxelsError> {
        let n = self.resolution();
        check_resolution(n)?;
        let cells = n * n * n;
        let (ids, column, field): (Vec<u32>, ArrayRef, Field) = match self {
            Voxels::Occupancy { grids, .. } => {
                let width = cells.div_ceil(8);
                let mut bytes = vec![0u8; width * grids.len()];
                for (row, (_, grid)) in grids.iter().enumerate() {
                    check_grid(row, grid.resolution(), n)?;
                    pack_bits(grid.as_slice(), &mut bytes[row * width..(row + 1) * width]);
                }
                let array = FixedSizeBinaryArray::try_new_with_len(
                    width as i32,
                    Buffer::from_vec(bytes),
                    None,
                    grids.len(),
                )
                .expect("consistent lengths: this is a bug in pipeline");
                let field = Field::new("occupancy", array.data_type().clone(), false);
                (grids.iter().map(|(id, _)| *id).collect(), Arc::new(array) as ArrayRef, field)
            }
            Voxels::Density { grids, .. } => {
                let mut values = Vec::with_capacity(cells * grids.len());
                for (row, (_, grid)) in grids.iter().enumerate() {
                    check_grid(row, grid.resolution(), n)?;
                    values.extend_from_slice(grid.as_slice());
                }
                let item = Arc::new(Field::new_list_field(DataType::Float32, false));
                let array = FixedSizeListArray::try_new_with_length(
                    item,
                    cells as i32,
                    Arc::new(Float32Array::from(values)),
                    None,
                    grids.len(),
                )
                .expect("consistent lengths: this is a bug in pipeline");
                let field = Field::new("density", array.data_type().clone(), false);
                (grids.iter().map(|(id, _)| *id).collect(), Arc::new(array) as ArrayRef, field)
            }
        };
        let metadata = HashMap::from([(RESOLUTION_KEY.to_string(), n.to_string())]);
        let schema = Schema::new(vec![Field::new("id", DataType::UInt32, false), field])
            .with_metadata(metadata);
        Ok(RecordBatch::try_new(Arc::new(schema), vec![Arc::new(UInt32Array::from(ids)), column])
            .expect("consistent columns: this is a bug in pipeline"))
    }

    /// Read a table, checking its schema, resolution and values (densities must be finite).
    pub fn from_table(batch: &RecordBatch) -> Result<Self, VoxelsError> {
        let schema = batch.schema();
        let n: usize = schema
            .metadata()
            .get(RESOLUTION_KEY)
            .ok_or_else(|| VoxelsError::Resolution("missing".into()))?
            .trim()
            .parse()
            .map_err(|e| VoxelsError::Resolution(format!("not a positive integer ({e})")))?;
        check_resolution(n)?;
        let cells = n * n * n;
        let ids = ids_column(batch)?;
        match (batch.column_by_name("occupancy"), batch.column_by_name("density")) {
            (Some(_), Some(_)) => Err(VoxelsError::BothColumns),
            (None, None) => Err(VoxelsError::MissingColumn("occupancy` or `density")),
            (Some(column), None) => {
                let width = cells.div_ceil(8);
                let expected = DataType::FixedSizeBinary(width as i32);
                let array =
                    column.as_fixed_size_binary_opt().filter(|a| *a.data_type() == expected);
                let array = array.ok_or_else(|| VoxelsError::WrongType {
                    column: "occupancy",
                    found: column.data_type().to_string(),
                    expected: format!("{expected} for resolution {n}"),
                })?;
                let mut grids = Vec::with_capacity(array.len());
                for (row, id) in ids.iter().enumerate() {
                    if array.is_null(row) {
                        return Err(row_error(row, *id, "occupancy is null"));
                    }
                    let data = unpack_bits(array.value(row), cells);
                    grids.push((*id, Grid::from_vec(n, data).expect("n³ values")));
                }
                Ok(Voxels::Occupancy { resolution: n, grids })
            }
            (None, Some(column)) => {
                let wrong = || VoxelsError::WrongType {
                    column: "density",
                    found: column.data_type().to_string(),
                    expected: format!("FixedSizeList({cells} x Float32) for resolution {n}"),
                };
                let array = column.as_fixed_size_list_opt().ok_or_else(wrong)?;
                if array.value_length() as usize != cells {
                    return Err(wrong());
                }
                let values = array.values().as_primitive_opt::<arrow::datatypes::Float32Type>();
                let values = values.ok_or_else(wrong)?;
                let mut grids = Vec::with_capacity(array.len());
                for (row, id) in ids.iter().enumerate() {
                    if array.is_null(row) {
                        return Err(row_error(row, *id, "density is null"));
                    }
                    // The values are sliced with the array: row `row` starts at value `row·n³`.
                    let start = row * cells;
                    let slice = values.slice(start, cells);
                    if slice.null_count() > 0 {
                        return Err(row_error(row, *id, "density holds null values"));
                    }
                    let data = slice.values().to_vec();
                    if let Some(bad) = data.iter().position(|v| !v.is_finite()) {
                        let message = format!("density is not finite at voxel index {bad}");
                        return Err(row_error(row, *id, &message));
                    }
                    grids.push((*id, Grid::from_vec(n, data).expect("n³ values")));
                }
                Ok(Voxels::Density { resolution: n, grids })
            }
        }
    }
}

fn check_resolution(n: usize) -> Result<(), VoxelsError> {
    if n == 0 || n > MAX_RESOLUTION {
        return Err(VoxelsError::Resolution(format!("{n} is outside 1..={MAX_RESOLUTION}")));
    }
    Ok(())
}

fn check_grid(row: usize, found: usize, n: usize) -> Result<(), VoxelsError> {
    if found != n {
        return Err(VoxelsError::Row {
            row,
            message: format!("grid resolution {found} differs from the table's {n}"),
        });
    }
    Ok(())
}

fn row_error(row: usize, id: u32, message: &str) -> VoxelsError {
    VoxelsError::Row { row, message: format!("(id {id}) {message}") }
}

fn ids_column(batch: &RecordBatch) -> Result<Vec<u32>, VoxelsError> {
    let column = batch.column_by_name("id").ok_or(VoxelsError::MissingColumn("id"))?;
    let ids = column.as_primitive_opt::<UInt32Type>().ok_or_else(|| VoxelsError::WrongType {
        column: "id",
        found: column.data_type().to_string(),
        expected: DataType::UInt32.to_string(),
    })?;
    if let Some(row) = (0..ids.len()).find(|&i| ids.is_null(i)) {
        return Err(VoxelsError::Row { row, message: "id is null".into() });
    }
    Ok(ids.values().to_vec())
}

/// Pack booleans into bytes, least significant bit first.
pub fn pack_bits(bits: &[bool], out: &mut [u8]) {
    out.fill(0);
    for (chunk, byte) in bits.chunks(8).zip(out.iter_mut()) {
        *byte = chunk.iter().enumerate().fold(0u8, |acc, (i, &b)| acc | ((b as u8) << i));
    }
}

/// Unpack the first `count` bits, least significant bit first.
pub fn unpack_bits(bytes: &[u8], count: usize) -> Vec<bool> {
    (0..count).map(|i| bytes[i / 8] >> (i % 8) & 1 == 1).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn occupancy_sample() -> Voxels {
        let n = 4;
        let grids = (0..3u32)
            .map(|id| {
                let mut g = Grid::<bool>::new(n);
                for (i, v) in g.as_mut_slice().iter_mut().enumerate() {
                    *v = (i as u32 * 7 + id).is_multiple_of(3);
                }
                (id * 10, g)
            })
            .collect();
        Voxels::Occupancy { resolution: n, grids }
    }

    #[test]
    fn occupancy_round_trips() {
        let v = occupancy_sample();
        let table = v.to_table().unwrap();
        assert_eq!(table.schema().metadata()[RESOLUTION_KEY], "4");
        assert_eq!(table.column(1).data_type(), &DataType::FixedSizeBinary(8));
        assert_eq!(Voxels::from_table(&table).unwrap(), v);
    }

    #[test]
    fn bit_order_is_lsb_first_in_x_fastest_order() {
        let mut g = Grid::<bool>::new(2);
        g.set(1, 0, 0, true); // index 1
        g.set(1, 1, 1, true); // index 7
        let v = Voxels::Occupancy { resolution: 2, grids: vec![(5, g)] };
        let table = v.to_table().unwrap();
        let bytes = table.column(1).as_fixed_size_binary().value(0).to_vec();
        assert_eq!(bytes, vec![0b1000_0010]);
    }

    #[test]
    fn density_round_trips_and_occupancy_converts() {
        let n = 3;
        let data: Vec<f32> = (0..27).map(|i| i as f32 / 27.0).collect();
        let v =
            Voxels::Density { resolution: n, grids: vec![(1, Grid::from_vec(n, data).unwrap())] };
        let table = v.to_table().unwrap();
        assert_eq!(Voxels::from_table(&table).unwrap(), v);
        let dens = occupancy_sample().into_density();
        assert_eq!(dens[0].1.as_slice()[0], 1.0);
        assert_eq!(dens[0].1.as_slice()[1], 0.0);
    }

    #[test]
    fn empty_table_keeps_resolution() {
        let v = Voxels::Occupancy { resolution: 32, grids: vec![] };
        let back = Voxels::from_table(&v.to_table().unwrap()).unwrap();
        assert_eq!(back.resolution(), 32);
        assert!(back.is_empty());
    }

    #[test]
    fn grid_of_wrong_resolution_is_refused() {
        let v =
            Voxels::Occupancy { resolution: 8, grids: vec![(0, Grid::new(8)), (1, Grid::new(4))] };
        let err = v.to_table().unwrap_err();
        assert!(err.to_string().starts_with("row 1:"), "{err}");
    }

    fn with_metadata(table: &RecordBatch, value: Option<&str>) -> RecordBatch {
        let mut schema = table.schema().as_ref().clone();
        schema.metadata.clear();
        if let Some(value) = value {
            schema.metadata.insert(RESOLUTION_KEY.to_string(), value.to_string());
        }
        RecordBatch::try_new(Arc::new(schema), table.columns().to_vec()).unwrap()
    }

    #[test]
    fn wrong_resolution_metadata_is_refused() {
        let table = occupancy_sample().to_table().unwrap();
        let err = Voxels::from_table(&with_metadata(&table, Some("8"))).unwrap_err();
        assert!(matches!(err, VoxelsError::WrongType { column: "occupancy", .. }), "{err}");
        let err = Voxels::from_table(&with_metadata(&table, None)).unwrap_err();
        assert_eq!(err.to_string(), "schema metadata `resolution`: missing");
        let err = Voxels::from_table(&with_metadata(&table, Some("x"))).unwrap_err();
        assert!(matches!(err, VoxelsError::Resolution(_)), "{err}");
        let err = Voxels::from_table(&with_metadata(&table, Some("0"))).unwrap_err();
        assert!(matches!(err, VoxelsError::Resolution(_)), "{err}");
    }

    #[test]
    fn wrong_schema_is_refused() {
        let schema = Schema::new(vec![Field::new("id", DataType::Int64, false)])
            .with_metadata(HashMap::from([(RESOLUTION_KEY.into(), "2".into())]));
        let table = RecordBatch::try_new(
            Arc::new(schema),
            vec![Arc::new(arrow::array::Int64Array::from(vec![1i64])) as ArrayRef],
        )
        .unwrap();
        let err = Voxels::from_table(&table).unwrap_err();
        assert!(matches!(err, VoxelsError::WrongType { column: "id", .. }), "{err}");
        let density = Voxels::Density { resolution: 2, grids: vec![(0, Grid::new(2))] };
        let only_id = with_metadata(&density.to_table().unwrap().project(&[0]).unwrap(), Some("2"));
        let err = Voxels::from_table(&only_id).unwrap_err();
        assert_eq!(err.to_string(), "missing column `occupancy` or `density`");
        let occupancy = occupancy_sample().to_table().unwrap();
        let both = RecordBatch::try_new(
            Arc::new(
                Schema::new(vec![
                    Field::new("id", DataType::UInt32, false),
                    occupancy.schema().field(1).clone(),
                    Field::new("density", DataType::Float32, false),
                ])
                .with_metadata(occupancy.schema().metadata().clone()),
            ),
            vec![
                occupancy.column(0).clone(),
                occupancy.column(1).clone(),
                Arc::new(Float32Array::from(vec![0.0f32; 3])) as ArrayRef,
            ],
        )
        .unwrap();
        assert_eq!(Voxels::from_table(&both).unwrap_err(), VoxelsError::BothColumns);
    }

    #[test]
    fn nan_density_names_the_row() {
        let mut bad = Grid::<f32>::new(2);
        bad.as_mut_slice()[3] = f32::NAN;
        let v = Voxels::Density { resolution: 2, grids: vec![(0, Grid::new(2)), (9, bad)] };
        let err = Voxels::from_table(&v.to_table().unwrap()).unwrap_err();
        assert_eq!(err.to_string(), "row 1: (id 9) density is not finite at voxel index 3");
    }
}
