//! A fast path for the nested columns most of our bytes are in: `list<fixed_size_list<T, N>>`
//! with no nulls at any level (mesh vertices and faces, contact points and normals).
//!
//! parquet-rs's Arrow reader assembles a nested column level by level, visiting every leaf
//! value's definition and repetition level in `FixedSizeListArrayReader::consume_batch`: 490 M
//! of the 840 M instructions of a meshes-table read (callgrind, parquet 60), which made our read
//! slower than pyarrow's on the same file. Here the crate's own column reader still decodes the
//! pages (codecs, encodings, levels); only the two offsets arrays are built here, in one pass
//! over the repetition levels that also checks the shape.
//!
//! The fast path takes a column only when its Arrow field and every child are declared
//! non-nullable, the Parquet leaf has the levels that implies (2 definition, 2 repetition), and
//! the values are a primitive type. Anything else (nullable fields, as pyarrow and polars write
//! them, an inner list of another length, an empty inner list) gives `None` and the column goes
//! through the Arrow reader, which reads every layout and names what is wrong.

use std::sync::Arc;

use arrow::array::{ArrayRef, FixedSizeListArray, ListArray, PrimitiveArray};
use arrow::buffer::{Buffer, OffsetBuffer, ScalarBuffer};
use arrow::datatypes::{
    ArrowNativeType, ArrowPrimitiveType, DataType, Field, FieldRef, Float32Type, Float64Type,
    Int32Type, Int64Type, UInt32Type, UInt64Type,
};
use parquet::column::reader::{ColumnReader, ColumnReaderImpl};
use parquet::data_type::DataType as ParquetType;
use parquet::file::metadata::ParquetMetaData;
use parquet::file::properties::ReaderProperties;
use parquet::file::reader::{ChunkReader, RowGroupReader};
use parquet::file::serialized_reader::SerializedRowGroupReader;

/// Root column `column` of the row groups `groups`, as `want` (the canonical
/// `list<fixed_size_list<T, N>>` type), when the fast path takes it; `None` when the Arrow
/// reader must (see the module docs), including on any error, which that reader then reports.
pub(super) fn read_fixed_lists<R: ChunkReader + Clone + 'static>(
    source: &R,
    meta: &ParquetMetaData,
    file_field: &Field,
    column: usize,
    groups: &[usize],
    want: &DataType,
) -> Option<ArrayRef> {
    let (outer, n, item) = shape(file_field, want)?;
    let descr = meta.file_metadata().schema_descr();
    let mut leaves = (0..descr.num_columns()).filter(|&l| descr.get_column_root_idx(l) == column);
    let leaf = leaves.next()?;
    if leaves.next().is_some() {
        return None;
    }
    let col = descr.column(leaf);
    if col.max_def_level() != 2 || col.max_rep_level() != 2 {
        return None;
    }
    let read = Read { source: Arc::new(source.clone()), meta, leaf, groups, n: n as usize };
    use ColumnReader as C;
    let (values, offsets) = match item.data_type() {
        DataType::Float32 => read.values::<_, Float32Type>(|r| {
            if let C::FloatColumnReader(r) = r {
                Some(r)
            } else {
                None
            }
        })?,
        DataType::Float64 => read.values::<_, Float64Type>(|r| {
            if let C::DoubleColumnReader(r) = r {
                Some(r)
            } else {
                None
            }
        })?,
        DataType::Int32 => read.values::<_, Int32Type>(|r| {
            if let C::Int32ColumnReader(r) = r {
                Some(r)
            } else {
                None
            }
        })?,
        DataType::UInt32 => read.values::<_, UInt32Type>(|r| {
            if let C::Int32ColumnReader(r) = r {
                Some(r)
            } else {
                None
            }
        })?,
        DataType::Int64 => read.values::<_, Int64Type>(|r| {
            if let C::Int64ColumnReader(r) = r {
                Some(r)
            } else {
                None
            }
        })?,
        DataType::UInt64 => read.values::<_, UInt64Type>(|r| {
            if let C::Int64ColumnReader(r) = r {
                Some(r)
            } else {
                None
            }
        })?,
        _ => return None,
    };
    let triples = FixedSizeListArray::try_new(item, n, values, None).ok()?;
    let offsets = OffsetBuffer::new(ScalarBuffer::from(offsets));
    let list = ListArray::try_new(outer, offsets, Arc::new(triples), None).ok()?;
    Some(Arc::new(list))
}

/// Whether the fast path may take a column declared as `file_field` and read as `want` (it can
/// still decline when the levels say otherwise).
pub(super) fn takes(file_field: &Field, want: &DataType) -> bool {
    shape(file_field, want).is_some()
}

/// The outer list's element field, the inner fixed-size list's length and its item field
/// (all as `want` has them), when `file_field` (as the file declares it) and `want` are
/// non-nullable lists of fixed-size lists of one primitive type.
fn shape(file_field: &Field, want: &DataType) -> Option<(FieldRef, i32, FieldRef)> {
    if file_field.is_nullable() {
        return None;
    }
    let (DataType::List(f) | DataType::LargeList(f)) = file_field.data_type() else {
        return None;
    };
    let DataType::FixedSizeList(g, n) = f.data_type() else { return None };
    if f.is_nullable() || g.is_nullable() || *n <= 0 {
        return None;
    }
    let DataType::List(outer) = want else { return None };
    let DataType::FixedSizeList(item, m) = outer.data_type() else { return None };
    if m != n || item.data_type() != g.data_type() {
        return None;
    }
    Some((Arc::clone(outer), *n, Arc::clone(item)))
}

/// One leaf column of some row groups, to be read by the fast path.
struct Read<'a, R> {
    source: Arc<R>,
    meta: &'a ParquetMetaData,
    leaf: usize,
    groups: &'a [usize],
    n: usize,
}

impl<R: ChunkReader + 'static> Read<'_, R> {
    /// The values of every row group in one buffer, as Arrow type `A` (whose values have the
    /// physical type's layout), and the outer list's offsets; `None` when the levels are not
    /// those of non-null rows of non-null lists of exactly `n` values.
    fn values<P: ParquetType, A: ArrowPrimitiveType>(
        &self,
        typed: fn(ColumnReader) -> Option<ColumnReaderImpl<P>>,
    ) -> Option<(ArrayRef, Vec<i32>)>
    where
        P::T: ArrowNativeType,
    {
        if std::mem::size_of::<P::T>() != std::mem::size_of::<A::Native>() {
            return None;
        }
        // Levels per row group, as the footer says: the values are allocated once.
        let levels =
            |g: usize| usize::try_from(self.meta.row_group(g).column(self.leaf).num_values());
        let total = self.groups.iter().map(|&g| levels(g).ok()).sum::<Option<usize>>()?;
        let mut values = Vec::<P::T>::with_capacity(total);
        let mut offsets = Offsets { n: self.n, offsets: vec![0], count: 0 };
        let (mut def, mut rep) = (Vec::new(), Vec::new());
        for &g in self.groups {
            let group = self.meta.row_group(g);
            let rows = usize::try_from(group.num_rows()).ok()?;
            let props = Arc::new(ReaderProperties::builder().build());
            let page_index = self.meta.page_index_for_row_group(g);
            let reader =
                SerializedRowGroupReader::new(Arc::clone(&self.source), group, page_index, props)
                    .ok()?;
            let mut reader = typed(reader.get_column_reader(self.leaf).ok()?)?;
            // Levels are decoded some 64 Ki at a time into buffers that stay in cache; the
            // values go straight into the vector that becomes the Arrow buffer.
            let batch = (1 << 16) / (levels(g).ok()? / rows.max(1) + 1) + 1;
            offsets.offsets.reserve(rows);
            let mut done = 0;
            while done < rows {
                def.clear();
                rep.clear();
                // (records, values, levels) read.
                let (records, _, read) = reader
                    .read_records(
                        batch.min(rows - done),
                        Some(&mut def),
                        Some(&mut rep),
                        &mut values,
                    )
                    .ok()?;
                if records == 0 || read != def.len() || read != rep.len() {
                    return None;
                }
                offsets.rows(&def, &rep)?;
                done += records;
            }
        }
        if offsets.count != values.len() {
            return None;
        }
        let len = values.len();
        let buffer = Buffer::from_vec(values);
        Some((
            Arc::new(PrimitiveArray::<A>::new(ScalarBuffer::new(buffer, 0, len), None)),
            offsets.offsets,
        ))
    }
}

/// The outer list's offsets, built from the levels of whole rows.
struct Offsets {
    n: usize,
    offsets: Vec<i32>,
    /// Values so far (a multiple of `n`).
    count: usize,
}

impl Offsets {
    /// Adds the rows whose levels are `def` and `rep` (whole rows), or `None` when they are not
    /// non-null rows of lists of exactly `n` non-null values.
    fn rows(&mut self, def: &[i16], rep: &[i16]) -> Option<()> {
        if rep.first().is_some_and(|&r| r != 0) {
            return None;
        }
        if self.n == 3 && rep.len().is_multiple_of(3) && def.iter().all(|&d| d == 2) {
            return self.full_rows_of_triples(rep);
        }
        let (n, len) = (self.n, rep.len());
        let mut i = 0;
        while i < len {
            // A row starts at i.
            if rep[i] != 0 {
                return None;
            }
            if def[i] == 0 {
                // An empty row: one level.
                self.close_row(0)?;
                i += 1;
                continue;
            }
            let start = i;
            loop {
                // One inner list: n values, the first repeated at level 0 or 1, the rest at 2.
                let (r, d) = (rep.get(i + 1..i + n)?, &def[i..i + n]);
                if r.iter().any(|&r| r != 2) || d.iter().any(|&d| d != 2) {
                    return None;
                }
                i += n;
                if i == len || rep[i] != 1 {
                    break;
                }
            }
            self.close_row(i - start)?;
        }
        Some(())
    }

    /// [`Self::rows`] for triples when no row is empty (every definition level is 2): each
    /// triple's levels are `[0 or 1, 2, 2]`, and a 0 starts a row. Branch-free checks, so that
    /// this pass costs little beside decoding.
    fn full_rows_of_triples(&mut self, rep: &[i16]) -> Option<()> {
        let (triples, _) = rep.as_chunks::<3>();
        let mut ok = true;
        let mut start = 0;
        for (t, &[first, second, third]) in triples.iter().enumerate() {
            ok &= (first == 0 || first == 1) & (second == 2) & (third == 2);
            if first == 0 && t > start {
                self.close_row(3 * (t - start))?;
                start = t;
            }
        }
        if !ok {
            return None;
        }
        if !triples.is_empty() {
            self.close_row(3 * (triples.len() - start))?;
        }
        Some(())
    }

    fn close_row(&mut self, k: usize) -> Option<()> {
        self.count += k;
        self.offsets.push(i32::try_from(self.count / self.n).ok()?);
        Some(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::artifact::{table_to_parquet, TableFile};
    use crate::stage::{ArtifactType, Form};
    use arrow::array::{Array, AsArray, Float32Array, RecordBatch, UInt32Array};
    use arrow::datatypes::Schema;
    use bytes::Bytes;
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    use parquet::arrow::ArrowWriter;
    use parquet::file::properties::WriterProperties;

    const MESHES: ArtifactType = ArtifactType { name: "meshes", form: Form::Table, version: 1 };

    fn triples(item: DataType, nullable: bool) -> DataType {
        let inner = DataType::FixedSizeList(Arc::new(Field::new("item", item, nullable)), 3);
        DataType::List(Arc::new(Field::new("item", inner, nullable)))
    }

    /// A `list<fixed_size_list<T, 3>>` column with `rows[i]` triples in row i, values counting
    /// up from `start`.
    fn column(rows: &[usize], values: ArrayRef, nullable: bool) -> ArrayRef {
        let DataType::List(outer) = triples(values.data_type().clone(), nullable) else {
            unreachable!()
        };
        let DataType::FixedSizeList(item, _) = outer.data_type() else { unreachable!() };
        let inner = FixedSizeListArray::new(Arc::clone(item), 3, values, None);
        let offsets = OffsetBuffer::from_lengths(rows.iter().copied());
        Arc::new(ListArray::new(outer, offsets, Arc::new(inner), None))
    }

    /// Row lengths with empty rows, a row far longer than the rest (so that one level batch
    /// holds part of the table's rows and another one row), and many short ones.
    fn lengths() -> Vec<usize> {
        let mut rows = vec![0, 5, 0, 0, 40_000, 1, 0];
        rows.extend((0..3_000).map(|i| (i * 7919) % 37));
        rows.push(0);
        rows
    }

    fn table(nullable: bool) -> RecordBatch {
        let rows = lengths();
        let total: usize = rows.iter().sum();
        let floats = Float32Array::from_iter_values((0..3 * total).map(|i| i as f32 * 0.25 - 7.0));
        let ints = UInt32Array::from_iter_values(
            (0..3 * total).map(|i| (i as u32).wrapping_mul(2_654_435_761)),
        );
        let schema = Schema::new(vec![
            Field::new("vertices", triples(DataType::Float32, nullable), nullable),
            Field::new("faces", triples(DataType::UInt32, nullable), nullable),
        ]);
        let columns = vec![
            column(&rows, Arc::new(floats), nullable),
            column(&rows, Arc::new(ints), nullable),
        ];
        RecordBatch::try_new(Arc::new(schema), columns).unwrap()
    }

    /// What parquet-rs's Arrow reader makes of root column `column` of `bytes`.
    fn arrow_reader(bytes: &Bytes, column: usize) -> ArrayRef {
        let builder = ParquetRecordBatchReaderBuilder::try_new(bytes.clone()).unwrap();
        let mask = parquet::arrow::ProjectionMask::roots(builder.parquet_schema(), [column]);
        let batches: Vec<RecordBatch> =
            builder.with_projection(mask).build().unwrap().map(|b| b.unwrap()).collect();
        let parts: Vec<&dyn Array> = batches.iter().map(|b| b.column(0).as_ref()).collect();
        arrow::compute::concat(&parts).unwrap()
    }

    fn fast(bytes: &Bytes, column: usize, groups: &[usize]) -> Option<ArrayRef> {
        let meta =
            parquet::file::metadata::ParquetMetaDataReader::new().parse_and_finish(bytes).unwrap();
        let schema = parquet::arrow::parquet_to_arrow_schema(
            meta.file_metadata().schema_descr(),
            meta.file_metadata().key_value_metadata(),
        )
        .unwrap();
        let field = schema.field(column);
        read_fixed_lists(bytes, &meta, field, column, groups, field.data_type())
    }

    #[test]
    fn our_tables_take_the_fast_path_and_read_as_the_arrow_reader_reads_them() {
        let batch = table(false);
        let bytes = Bytes::from(table_to_parquet(&batch, &MESHES).unwrap());
        for column in 0..2 {
            let ours = fast(&bytes, column, &[0]).expect("a non-null list of triples is read here");
            assert_eq!(ours.as_ref(), arrow_reader(&bytes, column).as_ref());
            assert_eq!(ours.as_ref(), batch.column(column).as_ref());
        }
        let read = TableFile::from_bytes(bytes.to_vec()).unwrap().read_all().unwrap();
        assert_eq!(read.columns(), batch.columns());
    }

    #[test]
    fn several_row_groups_and_pages_join_in_order() {
        let batch = table(false);
        let props = WriterProperties::builder()
            .set_max_row_group_row_count(Some(700))
            .set_data_page_row_count_limit(50)
            .set_write_batch_size(50)
            .build();
        let mut bytes = Vec::new();
        let mut writer = ArrowWriter::try_new(&mut bytes, batch.schema(), Some(props)).unwrap();
        writer.write(&batch).unwrap();
        writer.close().unwrap();
        let bytes = Bytes::from(bytes);
        let groups = ParquetRecordBatchReaderBuilder::try_new(bytes.clone())
            .unwrap()
            .metadata()
            .num_row_groups();
        assert!(groups >= 4, "{groups} row groups");
        let all: Vec<usize> = (0..groups).collect();
        for column in 0..2 {
            let ours = fast(&bytes, column, &all).expect("fast path");
            assert_eq!(ours.as_ref(), batch.column(column).as_ref());
            // One row group alone: rows 700·g onwards.
            let second = fast(&bytes, column, &[1]).expect("fast path");
            assert_eq!(second.as_ref(), batch.column(column).slice(700, second.len()).as_ref());
        }
        let file = TableFile::from_bytes(bytes.to_vec()).unwrap();
        assert_eq!(file.read_all().unwrap().columns(), batch.columns());
        let third = file.row_group(2).unwrap();
        assert_eq!(
            third.column(1).as_ref(),
            batch.column(1).slice(1400, third.num_rows()).as_ref()
        );
    }

    #[test]
    fn nullable_fields_and_other_shapes_go_to_the_arrow_reader() {
        // Nullable at every level, as pyarrow and polars declare lists.
        let batch = table(true);
        let mut bytes = Vec::new();
        let mut writer = ArrowWriter::try_new(&mut bytes, batch.schema(), None).unwrap();
        writer.write(&batch).unwrap();
        writer.close().unwrap();
        let bytes = Bytes::from(bytes);
        assert!(fast(&bytes, 0, &[0]).is_none());
        let read = TableFile::from_bytes(bytes.to_vec()).unwrap().read_all().unwrap();
        assert_eq!(
            read.column(0).as_list::<i32>().values().len(),
            batch.column(0).as_list::<i32>().values().len()
        );
        assert_eq!(read.columns(), batch.columns());
        // A list of plain lists (DuckDB's layout) is not this path's either.
        let lists =
            arrow::array::ListArray::from_iter_primitive::<arrow::datatypes::Float32Type, _, _>(
                vec![Some(vec![Some(1.0), Some(2.0), Some(3.0)])],
            );
        let field = Field::new("v", lists.data_type().clone(), false);
        assert!(shape(&field, lists.data_type()).is_none());
    }
}
