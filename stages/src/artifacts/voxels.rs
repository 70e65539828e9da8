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
use arrow::datatypes::{DataType, Field, Float32Type, Schema, UInt32Type};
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
        let view = VoxelsView::new(batch)?;
        let n = view.resolution();
        if view.is_density() {
            let grids = (0..view.len())
                .map(|row| Ok((view.id(row), view.density(row)?)))
                .collect::<Result<_, VoxelsError>>()?;
            Ok(Voxels::Density { resolution: n, grids })
        } else {
            let grids = (0..view.len())
                .map(|row| Ok((view.id(row), view.occupancy(row, 0.5)?)))
                .collect::<Result<_, VoxelsError>>()?;
            Ok(Voxels::Occupancy { resolution: n, grids })
        }
    }
}

/// A voxels table whose schema and resolution were checked, read one grid at a time (so that a
/// stage holds the grids it works on, not all of them). Besides our own layout it reads the
/// binary column of tools without fixed-size binaries (DuckDB, polars) and the plain float
/// lists of tools without fixed-size lists (DuckDB), when every value has the resolution's size.
pub struct VoxelsView<'a> {
    resolution: usize,
    ids: Vec<u32>,
    column: GridColumn<'a>,
}

enum GridColumn<'a> {
    /// Bit-packed grids (fixed-size binary, or binary of the right width).
    Occupancy { array: &'a dyn Array },
    /// Float grids: `offsets[row]` is where row `row` starts in `values`.
    Density { array: &'a dyn Array, values: &'a Float32Array, offsets: Vec<usize> },
}

impl<'a> VoxelsView<'a> {
    /// Checks the schema, the resolution, the ids and the size of every grid.
    pub fn new(batch: &'a RecordBatch) -> Result<Self, VoxelsError> {
        let schema = batch.schema_ref();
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
        let column = match (batch.column_by_name("occupancy"), batch.column_by_name("density")) {
            (Some(_), Some(_)) => return Err(VoxelsError::BothColumns),
            (None, None) => return Err(VoxelsError::MissingColumn("occupancy` or `density")),
            (Some(column), None) => {
                let width = cells.div_ceil(8);
                let expected = DataType::FixedSizeBinary(width as i32);
                let wrong = || VoxelsError::WrongType {
                    column: "occupancy",
                    found: column.data_type().to_string(),
                    expected: format!(
                        "{expected} (or Binary of {width}-byte values) for resolution {n}"
                    ),
                };
                match column.data_type() {
                    t if *t == expected => {}
                    DataType::Binary => {
                        let array = column.as_binary::<i32>();
                        for (row, id) in ids.iter().enumerate() {
                            let len = array.value_length(row) as usize;
                            if !array.is_null(row) && len != width {
                                let message = format!(
                                    "occupancy holds {len} bytes, expected {width} for resolution {n}"
                                );
                                return Err(row_error(row, *id, &message));
                            }
                        }
                    }
                    _ => return Err(wrong()),
                }
                GridColumn::Occupancy { array: column.as_ref() }
            }
            (None, Some(column)) => {
                let wrong = || {
                    VoxelsError::WrongType {
                    column: "density",
                    found: column.data_type().to_string(),
                    expected: format!(
                        "FixedSizeList({cells} x Float32) (or List of {cells} Float32) for resolution {n}"
                    ),
                }
                };
                let (values, offsets) = match column.data_type() {
                    DataType::FixedSizeList(_, len) if *len as usize == cells => {
                        let array = column.as_fixed_size_list();
                        // The values are sliced with the array: row `row` starts at `row·n³`.
                        let values = array.values().as_primitive_opt::<Float32Type>();
                        (values.ok_or_else(wrong)?, (0..ids.len()).map(|r| r * cells).collect())
                    }
                    DataType::List(_) => {
                        let array = column.as_list::<i32>();
                        let values = array.values().as_primitive_opt::<Float32Type>();
                        let values = values.ok_or_else(wrong)?;
                        let offsets = array.value_offsets();
                        for (row, id) in ids.iter().enumerate() {
                            let len = (offsets[row + 1] - offsets[row]) as usize;
                            if !array.is_null(row) && len != cells {
                                let message = format!(
                                    "density holds {len} values, expected {cells} for resolution {n}"
                                );
                                return Err(row_error(row, *id, &message));
                            }
                        }
                        (values, offsets[..ids.len()].iter().map(|&o| o as usize).collect())
                    }
                    _ => return Err(wrong()),
                };
                GridColumn::Density { array: column.as_ref(), values, offsets }
            }
        };
        Ok(Self { resolution: n, ids, column })
    }

    /// The grid resolution `n`.
    pub fn resolution(&self) -> usize {
        self.resolution
    }

    /// The number of grids.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Whether the grids are densities (else occupancy).
    pub fn is_density(&self) -> bool {
        matches!(self.column, GridColumn::Density { .. })
    }

    /// The id of row `row`.
    pub fn id(&self, row: usize) -> u32 {
        self.ids[row]
    }

    /// The bit-packed bytes of an occupancy row.
    fn bits(&self, row: usize, array: &'a dyn Array) -> Result<&'a [u8], VoxelsError> {
        if array.is_null(row) {
            return Err(row_error(row, self.ids[row], "occupancy is null"));
        }
        Ok(match array.data_type() {
            DataType::Binary => array.as_binary::<i32>().value(row),
            _ => array.as_fixed_size_binary().value(row),
        })
    }

    /// The values of a density row, checked (no nulls, finite).
    fn values(
        &self,
        row: usize,
        array: &dyn Array,
        values: &'a Float32Array,
        offsets: &[usize],
    ) -> Result<&'a [f32], VoxelsError> {
        let id = self.ids[row];
        if array.is_null(row) {
            return Err(row_error(row, id, "density is null"));
        }
        let cells = self.resolution.pow(3);
        let start = offsets[row];
        if values.nulls().is_some_and(|nulls| nulls.slice(start, cells).null_count() > 0) {
            return Err(row_error(row, id, "density holds null values"));
        }
        let data = &values.values()[start..start + cells];
        if let Some(bad) = data.iter().position(|v| !v.is_finite()) {
            return Err(row_error(row, id, &format!("density is not finite at voxel index {bad}")));
        }
        Ok(data)
    }

    /// Row `row` as floats: occupancy as 0.0 / 1.0, densities as they are.
    pub fn density(&self, row: usize) -> Result<Grid<f32>, VoxelsError> {
        let n = self.resolution;
        let data = match &self.column {
            GridColumn::Occupancy { array, .. } => {
                unpack_bits_as_floats(self.bits(row, *array)?, n * n * n)
            }
            GridColumn::Density { array, values, offsets } => {
                self.values(row, *array, values, offsets)?.to_vec()
            }
        };
        Ok(Grid::from_vec(n, data).expect("n³ values"))
    }

    /// Row `row` as occupancy: densities become `value > level`, occupancy stays as it is.
    pub fn occupancy(&self, row: usize, level: f32) -> Result<Grid<bool>, VoxelsError> {
        let n = self.resolution;
        let data = match &self.column {
            GridColumn::Occupancy { array, .. } => unpack_bits(self.bits(row, *array)?, n * n * n),
            GridColumn::Density { array, values, offsets } => {
                self.values(row, *array, values, offsets)?.iter().map(|&v| v > level).collect()
            }
        };
        Ok(Grid::from_vec(n, data).expect("n³ values"))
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
    unpack_as(bytes, count, false, true)
}

/// The first `count` bits of `bytes` (least significant first) as 0.0 and 1.0.
pub fn unpack_bits_as_floats(bytes: &[u8], count: usize) -> Vec<f32> {
    unpack_as(bytes, count, 0.0, 1.0)
}

/// The first `count` bits of `bytes`, least significant first, as `zero` and `one`: a byte at a
/// time, eight cells per byte.
fn unpack_as<T: Copy>(bytes: &[u8], count: usize, zero: T, one: T) -> Vec<T> {
    let mut out = vec![zero; count.next_multiple_of(8)];
    for (cells, &byte) in out.chunks_exact_mut(8).zip(&bytes[..count.div_ceil(8)]) {
        for (bit, cell) in cells.iter_mut().enumerate() {
            if byte >> bit & 1 == 1 {
                *cell = one;
            }
        }
    }
    out.truncate(count);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unpacking_matches_bit_by_bit_reading() {
        let bytes: Vec<u8> =
            (0..40u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect();
        for count in [0, 1, 7, 8, 9, 63, 64, 65, 319, 320] {
            let naive: Vec<bool> = (0..count).map(|i| bytes[i / 8] >> (i % 8) & 1 == 1).collect();
            assert_eq!(unpack_bits(&bytes, count), naive, "{count} bits");
            let floats: Vec<f32> = naive.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
            assert_eq!(unpack_bits_as_floats(&bytes, count), floats, "{count} bits as floats");
        }
        assert_eq!(
            unpack_bits(&[0b1000_0001], 8),
            [true, false, false, false, false, false, false, true]
        );
    }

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
