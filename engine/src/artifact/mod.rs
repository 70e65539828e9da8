//! Artifacts as bytes: Arrow record batches ⇄ Parquet with fixed writer properties, and files
//! stored as they are.
//!
//! The same table always gives the same bytes (so the same digest): compression is zstd at a
//! fixed level, each column's encoding is fixed by its type (see [`writer_properties`]),
//! `created_by` is fixed, statistics and page indexes (which could differ between library
//! versions) are off, and row groups end where the table's content says (after 64 Ki
//! rows, or after the row at which the rows' values reach 16 MiB), not where a writer happened
//! to hand over its batches: [`TableEncoder`] encodes a table pushed in any number of batches to
//! the same bytes as [`table_to_parquet`] encodes it whole, one row group at a time (its
//! columns encoded in parallel), so that a stage's memory grows with a row group, not with the
//! table. The artifact type's name and version are written into the Parquet key-value metadata
//! (`pipeline.artifact`, `pipeline.artifact_version`); the batch's own schema metadata (for
//! example `resolution`) is kept through Arrow's embedded schema and comes back unchanged.
//!
//! Reading accepts what other tools write: every codec (snappy, gzip, LZ4 raw and
//! Hadoop-framed, brotli, zstd, none), dictionary and plain pages, any number of row groups, and
//! [`TableFile`] reads them one row group at a time. Layouts that only differ in their offsets
//! or in how values are held come back as the plain types our tables use: `large_list` (and list
//! views) as `list`, `large_utf8`/`utf8_view` as `utf8`, `large_binary`/`binary_view` as
//! `binary`, dictionary-encoded columns as their values. Nullable columns stay as they are: the
//! readers of each artifact refuse a null where they need a value, naming the column and row.

use std::fs::File;
use std::io::{Read, Write};
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, AsArray, OffsetSizeTrait, RecordBatch};
use arrow::datatypes::{DataType, Field, FieldRef, Schema, SchemaRef};
use bytes::Bytes;
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder,
};
use parquet::arrow::arrow_writer::{compute_leaves, ArrowRowGroupWriterFactory};
use parquet::arrow::{ArrowSchemaConverter, ArrowWriter, ProjectionMask};
use parquet::basic::{Compression, Encoding, Type as PhysicalType, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties, WriterVersion};
use parquet::file::reader::{ChunkReader, Length};
use parquet::file::writer::SerializedFileWriter;
use rayon::prelude::*;

use crate::stage::{Artifact, ArtifactType, Form};

mod nested;

/// Parquet key-value metadata naming the artifact type.
pub const TYPE_KEY: &str = "pipeline.artifact";
/// Parquet key-value metadata holding the artifact type's version.
pub const VERSION_KEY: &str = "pipeline.artifact_version";
/// The `created_by` of every Parquet file (fixed: it must not change the bytes between builds).
pub const CREATED_BY: &str = "pipeline";
const ZSTD_LEVEL: i32 = 1;
/// A row group ends after this many rows…
pub const ROW_GROUP_ROWS: usize = 65536;
/// …or after the row at which the values of its rows reach this many bytes (as Arrow holds
/// them, see [`row_sizes`]). Tables below both limits are one row group, as before this limit
/// existed, and keep their bytes.
pub const ROW_GROUP_BYTES: u64 = 16 << 20;

/// Why an artifact could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum ArtifactError {
    #[error("expected {expected}, got {got}")]
    WrongForm { expected: &'static str, got: &'static str },
    #[error("cannot write parquet")]
    Write(#[source] parquet::errors::ParquetError),
    #[error("cannot read parquet")]
    Read(#[source] parquet::errors::ParquetError),
    #[error("cannot read arrow data")]
    Arrow(#[source] arrow::error::ArrowError),
    #[error("the table is a `{found}` artifact, not `{expected}`")]
    WrongType { expected: String, found: String },
    #[error("cannot write csv (csv holds only flat columns)")]
    Csv(#[source] arrow::error::ArrowError),
    #[error("a batch with columns {found} does not fit the table's columns {expected} (this is a bug in the stage kind)")]
    WrongBatch { expected: String, found: String },
    #[error("cannot write the table")]
    Io(#[source] std::io::Error),
}

fn form_name(a: &Artifact) -> &'static str {
    match a {
        Artifact::Table(_) => "a table",
        Artifact::File(_) => "a file",
    }
}

/// The bytes stored for `artifact` as type `ty`.
pub fn encode(artifact: &Artifact, ty: &ArtifactType) -> Result<Vec<u8>, ArtifactError> {
    let mut out = Vec::new();
    encode_into(artifact, ty, &mut out)?;
    Ok(out)
}

/// Writes the bytes stored for `artifact` as type `ty` to `out` (a table is encoded row group
/// by row group, without the whole file in memory).
pub fn encode_into<W: Write + Send>(
    artifact: &Artifact,
    ty: &ArtifactType,
    out: W,
) -> Result<W, ArtifactError> {
    match (artifact, ty.form) {
        (Artifact::Table(batch), Form::Table) => {
            let mut encoder = TableEncoder::new(out, batch.schema(), ty)?;
            encoder.write(batch)?;
            encoder.finish()
        }
        (Artifact::File(bytes), Form::File { .. }) => {
            let mut out = out;
            out.write_all(bytes).map_err(ArtifactError::Io)?;
            Ok(out)
        }
        (a, Form::Table) => {
            Err(ArtifactError::WrongForm { expected: "a table", got: form_name(a) })
        }
        (a, Form::File { .. }) => {
            Err(ArtifactError::WrongForm { expected: "a file", got: form_name(a) })
        }
    }
}

/// The artifact of type `ty` stored as `bytes`.
pub fn decode(bytes: Vec<u8>, ty: &ArtifactType) -> Result<Artifact, ArtifactError> {
    match ty.form {
        Form::File { .. } => Ok(Artifact::File(bytes)),
        Form::Table => {
            let table = TableFile::from_bytes(bytes)?;
            table.check_type(ty)?;
            Ok(Artifact::Table(table.read_all()?))
        }
    }
}

/// The fixed writer properties of a table with `schema`: zstd at level 1 (pyarrow's default),
/// and each leaf column encoded by its physical type, chosen for speed first: floats split by
/// byte stream (`BYTE_STREAM_SPLIT`: the exponent bytes of neighbouring values compress
/// together), integers as deltas (`DELTA_BINARY_PACKED`: ids and face indices are nearly
/// sequential), strings and variable-length binaries dictionary-encoded (names repeat), the
/// rest plain. Dictionaries are off elsewhere: building one hashes every value and is dropped
/// anyway when the values do not repeat (coordinates, packed voxel grids). pyarrow, polars,
/// DuckDB and Spark read all of these encodings.
pub fn writer_properties(ty: &ArtifactType, schema: &Schema) -> WriterProperties {
    let mut builder = WriterProperties::builder()
        .set_writer_version(WriterVersion::PARQUET_1_0)
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(ZSTD_LEVEL).unwrap_or_default()))
        .set_created_by(CREATED_BY.to_string())
        .set_statistics_enabled(EnabledStatistics::None)
        .set_write_page_header_statistics(false)
        .set_offset_index_disabled(true)
        .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
        .set_max_row_group_bytes(None)
        .set_dictionary_enabled(false)
        .set_key_value_metadata(Some(vec![
            KeyValue::new(TYPE_KEY.to_string(), ty.name.to_string()),
            KeyValue::new(VERSION_KEY.to_string(), ty.version.to_string()),
        ]));
    // A schema Parquet cannot hold fails when the writer is made, with the writer's own error.
    if let Ok(descr) = ArrowSchemaConverter::new().convert(schema) {
        for column in descr.columns() {
            let path = column.path().clone();
            builder = match column.physical_type() {
                PhysicalType::FLOAT | PhysicalType::DOUBLE => {
                    builder.set_column_encoding(path, Encoding::BYTE_STREAM_SPLIT)
                }
                PhysicalType::INT32 | PhysicalType::INT64 => {
                    builder.set_column_encoding(path, Encoding::DELTA_BINARY_PACKED)
                }
                PhysicalType::BYTE_ARRAY => builder.set_column_dictionary_enabled(path, true),
                _ => builder,
            };
        }
    }
    builder.build()
}

/// Parquet bytes of `batch`, tagged as `ty`.
pub fn table_to_parquet(batch: &RecordBatch, ty: &ArtifactType) -> Result<Vec<u8>, ArtifactError> {
    let mut encoder = TableEncoder::new(Vec::new(), batch.schema(), ty)?;
    encoder.write(batch)?;
    encoder.finish()
}

/// Encodes a table pushed batch by batch into Parquet on `W`, one row group at a time: the rows
/// of a row group are kept (as the caller's Arrow buffers) until the group is complete, then its
/// columns are encoded in parallel and written out. Where the groups end depends only on the
/// rows (see [`ROW_GROUP_BYTES`]), and each group's columns are encoded from one batch holding
/// exactly its rows, so the bytes do not depend on how the table was cut into batches nor on
/// the thread count.
pub struct TableEncoder<W: Write + Send> {
    file: SerializedFileWriter<W>,
    factory: ArrowRowGroupWriterFactory,
    schema: SchemaRef,
    pending: Vec<RecordBatch>,
    pending_rows: usize,
    pending_bytes: u64,
    row_groups: usize,
}

impl<W: Write + Send> TableEncoder<W> {
    /// An encoder of a table with `schema` (its metadata included), tagged as `ty`.
    pub fn new(out: W, schema: SchemaRef, ty: &ArtifactType) -> Result<Self, ArtifactError> {
        let writer =
            ArrowWriter::try_new(out, Arc::clone(&schema), Some(writer_properties(ty, &schema)))
                .map_err(ArtifactError::Write)?;
        let (file, factory) = writer.into_serialized_writer().map_err(ArtifactError::Write)?;
        Ok(Self {
            file,
            factory,
            schema,
            pending: Vec::new(),
            pending_rows: 0,
            pending_bytes: 0,
            row_groups: 0,
        })
    }

    /// The table's schema.
    pub fn schema(&self) -> &SchemaRef {
        &self.schema
    }

    /// Appends the rows of `batch`, whose columns must be the table's (names, types,
    /// nullability; its schema metadata is not looked at).
    pub fn write(&mut self, batch: &RecordBatch) -> Result<(), ArtifactError> {
        if batch.schema().fields() != self.schema.fields() {
            return Err(ArtifactError::WrongBatch {
                expected: describe(self.schema.fields()),
                found: describe(batch.schema().fields()),
            });
        }
        let rows = batch.num_rows();
        let mut start = 0;
        for (row, size) in row_sizes(batch).into_iter().enumerate() {
            self.pending_rows += 1;
            self.pending_bytes += size;
            if self.pending_rows >= ROW_GROUP_ROWS || self.pending_bytes >= ROW_GROUP_BYTES {
                self.pending.push(batch.slice(start, row + 1 - start));
                start = row + 1;
                self.flush_group()?;
            }
        }
        if start < rows {
            self.pending.push(batch.slice(start, rows - start));
        }
        Ok(())
    }

    /// Writes the last row group and the footer; returns the output.
    pub fn finish(mut self) -> Result<W, ArtifactError> {
        if self.pending_rows > 0 {
            self.flush_group()?;
        }
        self.file.into_inner().map_err(ArtifactError::Write)
    }

    fn flush_group(&mut self) -> Result<(), ArtifactError> {
        let group = if self.pending.len() == 1 {
            self.pending.pop().unwrap_or_else(|| RecordBatch::new_empty(Arc::clone(&self.schema)))
        } else {
            arrow::compute::concat_batches(&self.schema, &self.pending)
                .map_err(ArtifactError::Arrow)?
        };
        self.pending.clear();
        self.pending_rows = 0;
        self.pending_bytes = 0;
        // The leaves of every column, then every leaf's column chunk, in parallel; appended in
        // column order, exactly as `ArrowWriter` does it on one thread.
        let leaves: Vec<_> = self
            .schema
            .fields()
            .par_iter()
            .zip(group.columns().par_iter())
            .map(|(field, column)| compute_leaves(field, column))
            .collect::<Result<Vec<_>, _>>()
            .map_err(ArtifactError::Write)?
            .into_iter()
            .flatten()
            .collect();
        let writers =
            self.factory.create_column_writers(self.row_groups).map_err(ArtifactError::Write)?;
        let chunks = writers
            .into_par_iter()
            .zip(leaves.into_par_iter())
            .map(|(mut writer, leaf)| {
                writer.write(&leaf)?;
                writer.close()
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(ArtifactError::Write)?;
        drop(group);
        let mut row_group = self.file.next_row_group().map_err(ArtifactError::Write)?;
        for chunk in chunks {
            chunk.append_to_row_group(&mut row_group).map_err(ArtifactError::Write)?;
        }
        row_group.close().map_err(ArtifactError::Write)?;
        self.row_groups += 1;
        Ok(())
    }
}

fn describe(fields: &arrow::datatypes::Fields) -> String {
    let names: Vec<String> = fields
        .iter()
        .map(|f| {
            let null = if f.is_nullable() { " (nullable)" } else { "" };
            format!("{}: {}{null}", f.name(), f.data_type())
        })
        .collect();
    format!("[{}]", names.join(", "))
}

/// The size of each row of `batch`: the bytes its values take in Arrow buffers (strings and
/// lists by their lengths, fixed-width values by their width, nulls nothing). Depends only on
/// the table's content, so row groups do too.
pub fn row_sizes(batch: &RecordBatch) -> Vec<u64> {
    let mut sizes = vec![0u64; batch.num_rows()];
    for column in batch.columns() {
        add_sizes(column.as_ref(), &mut sizes);
    }
    sizes
}

/// Bytes of one value of a type whose values all have the same size.
fn fixed_width(dt: &DataType) -> Option<u64> {
    match dt {
        DataType::Boolean => Some(1),
        DataType::FixedSizeBinary(w) => u64::try_from(*w).ok(),
        DataType::FixedSizeList(f, n) => {
            fixed_width(f.data_type()).map(|w| w * u64::try_from(*n).unwrap_or(0))
        }
        dt => dt.primitive_width().map(|w| w as u64),
    }
}

fn add_sizes(array: &dyn Array, sizes: &mut [u64]) {
    let valid = |i: usize| !array.is_null(i);
    if let Some(w) = fixed_width(array.data_type()) {
        for (i, s) in sizes.iter_mut().enumerate() {
            if valid(i) {
                *s += w;
            }
        }
        return;
    }
    match array.data_type() {
        DataType::List(_) => {
            let list = array.as_list::<i32>();
            add_list(list.value_offsets(), list.values(), array, sizes);
        }
        DataType::LargeList(_) => {
            let list = array.as_list::<i64>();
            add_list(list.value_offsets(), list.values(), array, sizes);
        }
        DataType::Utf8 => add_lengths(array.as_string::<i32>().value_offsets(), array, sizes),
        DataType::LargeUtf8 => add_lengths(array.as_string::<i64>().value_offsets(), array, sizes),
        DataType::Binary => add_lengths(array.as_binary::<i32>().value_offsets(), array, sizes),
        DataType::LargeBinary => {
            add_lengths(array.as_binary::<i64>().value_offsets(), array, sizes)
        }
        DataType::FixedSizeList(_, n) => {
            let n = usize::try_from(*n).unwrap_or(0);
            let values = array.as_fixed_size_list().values();
            let mut inner = vec![0u64; values.len()];
            add_sizes(values.as_ref(), &mut inner);
            for (i, s) in sizes.iter_mut().enumerate() {
                if valid(i) {
                    *s += inner[i * n..(i + 1) * n].iter().sum::<u64>();
                }
            }
        }
        DataType::Struct(_) => {
            for child in array.as_struct().columns() {
                add_sizes(child.as_ref(), sizes);
            }
        }
        _ => {
            for (i, s) in sizes.iter_mut().enumerate() {
                if valid(i) {
                    *s += 8;
                }
            }
        }
    }
}

fn add_lengths<O: OffsetSizeTrait>(offsets: &[O], array: &dyn Array, sizes: &mut [u64]) {
    for (i, s) in sizes.iter_mut().enumerate() {
        if !array.is_null(i) {
            *s += (offsets[i + 1] - offsets[i]).as_usize() as u64;
        }
    }
}

fn add_list<O: OffsetSizeTrait>(
    offsets: &[O],
    values: &ArrayRef,
    array: &dyn Array,
    sizes: &mut [u64],
) {
    if let Some(w) = fixed_width(values.data_type()) {
        for (i, s) in sizes.iter_mut().enumerate() {
            if !array.is_null(i) {
                *s += (offsets[i + 1] - offsets[i]).as_usize() as u64 * w;
            }
        }
        return;
    }
    let lo = offsets.first().map_or(0, |o| o.as_usize());
    let hi = offsets.last().map_or(0, |o| o.as_usize());
    let mut inner = vec![0u64; hi - lo];
    add_sizes(values.slice(lo, hi - lo).as_ref(), &mut inner);
    for (i, s) in sizes.iter_mut().enumerate() {
        if !array.is_null(i) {
            let (a, b) = (offsets[i].as_usize() - lo, offsets[i + 1].as_usize() - lo);
            *s += inner[a..b].iter().sum::<u64>();
        }
    }
}

/// A Parquet table read one row group at a time (or whole), from a file or from bytes. The
/// footer is read when it is opened; columns are decoded in parallel.
pub struct TableFile {
    source: Source,
    metadata: ArrowReaderMetadata,
    schema: SchemaRef,
    found: Option<String>,
}

impl std::fmt::Debug for TableFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TableFile")
            .field("rows", &self.num_rows())
            .field("row_groups", &self.num_row_groups())
            .field("type", &self.found)
            .finish()
    }
}

impl TableFile {
    /// Opens the Parquet file `file` (read with positional reads, so that columns decode in
    /// parallel).
    pub fn open(file: File) -> Result<Self, ArtifactError> {
        Self::new(Source::File(PosFile::new(file)))
    }

    /// The Parquet table in `bytes`.
    pub fn from_bytes(bytes: Vec<u8>) -> Result<Self, ArtifactError> {
        Self::new(Source::Bytes(Bytes::from(bytes)))
    }

    fn new(source: Source) -> Result<Self, ArtifactError> {
        let metadata = ArrowReaderMetadata::load(&source, ArrowReaderOptions::new())
            .map_err(ArtifactError::Read)?;
        let mut kv = metadata.schema().metadata().clone();
        let found = kv.remove(TYPE_KEY);
        kv.remove(VERSION_KEY);
        let fields: Vec<FieldRef> =
            metadata.schema().fields().iter().map(canonical_field).collect();
        let schema = Arc::new(Schema::new_with_metadata(fields, kv));
        Ok(Self { source, metadata, schema, found })
    }

    /// The artifact type name the table is tagged with, if any (tables from other tools have
    /// none).
    pub fn type_name(&self) -> Option<&str> {
        self.found.as_deref()
    }

    /// Refuses a table tagged as another artifact type than `ty`.
    pub fn check_type(&self, ty: &ArtifactType) -> Result<(), ArtifactError> {
        match &self.found {
            Some(name) if name != ty.name => {
                Err(ArtifactError::WrongType { expected: ty.name.to_string(), found: name.clone() })
            }
            _ => Ok(()),
        }
    }

    /// The schema of the batches read: the plain types (see the module docs) and the table's
    /// own metadata, without the type tags.
    pub fn schema(&self) -> &SchemaRef {
        &self.schema
    }

    /// The Parquet footer (codecs, row groups, key-value metadata).
    pub fn parquet_metadata(&self) -> &parquet::file::metadata::ParquetMetaData {
        self.metadata.metadata()
    }

    pub fn num_rows(&self) -> usize {
        usize::try_from(self.metadata.metadata().file_metadata().num_rows()).unwrap_or(0)
    }

    pub fn num_row_groups(&self) -> usize {
        self.metadata.metadata().num_row_groups()
    }

    /// The rows of row group `index`.
    pub fn row_group(&self, index: usize) -> Result<RecordBatch, ArtifactError> {
        let rows = self.metadata.metadata().row_group(index).num_rows();
        self.read(Some(index), usize::try_from(rows).unwrap_or(0))
    }

    /// Every row, in one batch.
    pub fn read_all(&self) -> Result<RecordBatch, ArtifactError> {
        self.read(None, self.num_rows())
    }

    /// The rows of one row group (or all), each top-level column of each row group decoded on
    /// its own task, then each column's parts joined in row-group order.
    fn read(&self, group: Option<usize>, rows: usize) -> Result<RecordBatch, ArtifactError> {
        let count = self.schema.fields().len();
        let meta = self.metadata.metadata();
        let groups: Vec<(Option<usize>, usize)> = match group {
            Some(_) => vec![(group, rows)],
            None if meta.num_row_groups() > 1 => (0..meta.num_row_groups())
                .map(|g| (Some(g), usize::try_from(meta.row_group(g).num_rows()).unwrap_or(0)))
                .collect(),
            None => vec![(None, rows)],
        };
        // A column the nested fast path reads takes every row group in one task, into one
        // buffer (no concatenation afterwards); the others take a task per row group.
        let whole: Vec<bool> = (0..count)
            .map(|c| {
                groups.len() > 1
                    && nested::takes(
                        self.metadata.schema().field(c),
                        self.schema.field(c).data_type(),
                    )
            })
            .collect();
        let parts = (0..count * groups.len())
            .into_par_iter()
            .map(|task| {
                let (column, part) = (task / groups.len(), task % groups.len());
                match (whole[column], part) {
                    (true, 0) => self.read_column(None, self.num_rows(), column).map(Some),
                    (true, _) => Ok(None),
                    (false, _) => {
                        let (g, rows) = groups[part];
                        self.read_column(g, rows, column).map(Some)
                    }
                }
            })
            .collect::<Result<Vec<_>, _>>()?;
        let columns = parts
            .chunks(groups.len())
            .map(|parts| match parts {
                [Some(one), ..] if parts[1..].iter().all(Option::is_none) => Ok(Arc::clone(one)),
                _ => {
                    let refs: Vec<&dyn Array> =
                        parts.iter().flatten().map(|a| a.as_ref()).collect();
                    arrow::compute::concat(&refs).map_err(ArtifactError::Arrow)
                }
            })
            .collect::<Result<Vec<_>, _>>()?;
        RecordBatch::try_new_with_options(
            Arc::clone(&self.schema),
            columns,
            &arrow::array::RecordBatchOptions::new().with_row_count(Some(rows)),
        )
        .map_err(ArtifactError::Arrow)
    }

    fn read_column(
        &self,
        group: Option<usize>,
        rows: usize,
        column: usize,
    ) -> Result<ArrayRef, ArtifactError> {
        let want = self.schema.field(column).data_type();
        let meta = self.metadata.metadata();
        let groups: Vec<usize> = match group {
            Some(g) => vec![g],
            None => (0..meta.num_row_groups()).collect(),
        };
        let file_field = self.metadata.schema().field(column);
        if let Some(array) =
            nested::read_fixed_lists(&self.source, meta, file_field, column, &groups, want)
        {
            return Ok(array);
        }
        let builder = ParquetRecordBatchReaderBuilder::new_with_metadata(
            self.source.clone(),
            self.metadata.clone(),
        );
        let mask = ProjectionMask::roots(builder.parquet_schema(), [column]);
        let mut builder = builder.with_projection(mask).with_batch_size(rows.max(1));
        if let Some(g) = group {
            builder = builder.with_row_groups(vec![g]);
        }
        let reader = builder.build().map_err(ArtifactError::Read)?;
        let mut parts = Vec::new();
        for batch in reader {
            parts.push(Arc::clone(batch.map_err(ArtifactError::Arrow)?.column(0)));
        }
        let array = match parts.as_slice() {
            [] => arrow::array::new_empty_array(self.metadata.schema().field(column).data_type()),
            [one] => Arc::clone(one),
            _ => {
                let refs: Vec<&dyn Array> = parts.iter().map(|a| a.as_ref()).collect();
                arrow::compute::concat(&refs).map_err(ArtifactError::Arrow)?
            }
        };
        if array.data_type() == want {
            Ok(array)
        } else {
            arrow::compute::cast(&array, want).map_err(ArtifactError::Arrow)
        }
    }
}

/// The plain type for values of `dt` (see the module docs).
fn canonical_type(dt: &DataType) -> DataType {
    match dt {
        DataType::List(f)
        | DataType::LargeList(f)
        | DataType::ListView(f)
        | DataType::LargeListView(f) => DataType::List(canonical_field(f)),
        DataType::FixedSizeList(f, n) => DataType::FixedSizeList(canonical_field(f), *n),
        DataType::LargeUtf8 | DataType::Utf8View => DataType::Utf8,
        DataType::LargeBinary | DataType::BinaryView => DataType::Binary,
        DataType::Dictionary(_, values) => canonical_type(values),
        DataType::Struct(fields) => DataType::Struct(fields.iter().map(canonical_field).collect()),
        other => other.clone(),
    }
}

fn canonical_field(f: &FieldRef) -> FieldRef {
    let ty = canonical_type(f.data_type());
    if &ty == f.data_type() {
        Arc::clone(f)
    } else {
        Arc::new(Field::clone(f).with_data_type(ty))
    }
}

/// Where a [`TableFile`] reads from.
#[derive(Clone)]
enum Source {
    File(PosFile),
    Bytes(Bytes),
}

/// A file read at explicit offsets (`pread`), so that readers on several threads never share a
/// file position (a `File`'s clones do).
#[derive(Clone)]
struct PosFile {
    file: Arc<File>,
    len: u64,
}

impl PosFile {
    fn new(file: File) -> Self {
        let len = file.metadata().map(|m| m.len()).unwrap_or(0);
        Self { file: Arc::new(file), len }
    }

    fn read_at(&self, buf: &mut [u8], offset: u64) -> std::io::Result<usize> {
        #[cfg(unix)]
        {
            std::os::unix::fs::FileExt::read_at(self.file.as_ref(), buf, offset)
        }
        #[cfg(windows)]
        {
            std::os::windows::fs::FileExt::seek_read(self.file.as_ref(), buf, offset)
        }
    }
}

/// A reader of a [`PosFile`] from some offset on.
struct PosRead {
    file: PosFile,
    at: u64,
}

impl Read for PosRead {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.file.read_at(buf, self.at)?;
        self.at += n as u64;
        Ok(n)
    }
}

/// What [`Source::get_read`] returns.
enum SourceRead {
    File(PosRead),
    Bytes(bytes::buf::Reader<Bytes>),
}

impl Read for SourceRead {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        match self {
            SourceRead::File(r) => r.read(buf),
            SourceRead::Bytes(r) => r.read(buf),
        }
    }
}

impl Length for Source {
    fn len(&self) -> u64 {
        match self {
            Source::File(f) => f.len,
            Source::Bytes(b) => b.len() as u64,
        }
    }
}

impl ChunkReader for Source {
    type T = SourceRead;

    fn get_read(&self, start: u64) -> parquet::errors::Result<SourceRead> {
        match self {
            Source::File(f) => Ok(SourceRead::File(PosRead { file: f.clone(), at: start })),
            Source::Bytes(b) => b.get_read(start).map(SourceRead::Bytes),
        }
    }

    fn get_bytes(&self, start: u64, length: usize) -> parquet::errors::Result<Bytes> {
        match self {
            Source::File(f) => {
                let mut buf = vec![0u8; length];
                let mut filled = 0;
                while filled < length {
                    let n = f.read_at(&mut buf[filled..], start + filled as u64)?;
                    if n == 0 {
                        return Err(parquet::errors::ParquetError::EOF(format!(
                            "expected {length} bytes at offset {start}, the file ends after {filled}"
                        )));
                    }
                    filled += n;
                }
                Ok(Bytes::from(buf))
            }
            Source::Bytes(b) => b.get_bytes(start, length),
        }
    }
}

/// The table in Parquet `bytes` (all row groups in one batch) and the artifact type name it is
/// tagged with, if any. The schema metadata is the batch's own, without the type tags.
pub fn parquet_to_table(bytes: Vec<u8>) -> Result<(RecordBatch, Option<String>), ArtifactError> {
    let table = TableFile::from_bytes(bytes)?;
    Ok((table.read_all()?, table.found.clone()))
}

/// One member's axis values (axis name → tag), as gathered inputs carry them.
pub type Tags = std::collections::BTreeMap<String, serde_json::Value>;

/// Schema metadata of a gathered table: the JSON list of its axis columns' names.
pub const AXES_KEY: &str = "pipeline.axes";

/// Why members of a gathered input could not be put into one table.
#[derive(Debug, thiserror::Error)]
pub enum GatherError {
    #[error("axis `{0}` has the name of a column of the gathered table; rename the axis")]
    Clash(String),
    #[error("the instances' tables have different columns")]
    Columns(#[source] arrow::error::ArrowError),
}

/// One table of every member's rows, in the given order, with one column per axis first
/// (named by the axis; int64 when every value is a whole number, float64 when every value is a
/// number, boolean, else utf8) and the axis names in the schema metadata under [`AXES_KEY`].
/// The other metadata is the first member's. This is what a stage sees on a `stage.port[*]`
/// input and what an `outputs:` entry `stage.port[*]` writes.
pub fn gather_tables(members: &[(&Tags, &RecordBatch)]) -> Result<RecordBatch, GatherError> {
    use arrow::array::{ArrayRef, BooleanArray, Float64Array, Int64Array, StringArray};
    use arrow::datatypes::{DataType, Field};
    use serde_json::Value;

    let axes: Vec<String> =
        members.first().map(|(t, _)| t.keys().cloned().collect()).unwrap_or_default();
    let first_schema = members.first().map(|(_, b)| b.schema());
    let mut fields: Vec<Field> = Vec::new();
    let mut kinds = Vec::new();
    for axis in &axes {
        if first_schema.as_ref().is_some_and(|s| s.field_with_name(axis).is_ok()) {
            return Err(GatherError::Clash(axis.clone()));
        }
        let values: Vec<&Value> = members.iter().filter_map(|(t, _)| t.get(axis)).collect();
        let ty = if values.iter().all(|v| v.as_i64().is_some()) {
            DataType::Int64
        } else if values.iter().all(|v| v.is_number()) {
            DataType::Float64
        } else if values.iter().all(|v| v.is_boolean()) {
            DataType::Boolean
        } else {
            DataType::Utf8
        };
        fields.push(Field::new(axis, ty.clone(), false));
        kinds.push(ty);
    }
    let mut metadata = first_schema.as_ref().map(|s| s.metadata().clone()).unwrap_or_default();
    metadata.insert(AXES_KEY.to_string(), serde_json::to_string(&axes).unwrap_or_default());
    if let Some(s) = &first_schema {
        fields.extend(s.fields().iter().map(|f| f.as_ref().clone()));
    }
    let schema = Arc::new(Schema::new_with_metadata(fields, metadata));
    let mut batches = Vec::with_capacity(members.len());
    for (tags, batch) in members {
        let n = batch.num_rows();
        let mut columns: Vec<ArrayRef> = Vec::with_capacity(schema.fields().len());
        for (axis, ty) in axes.iter().zip(&kinds) {
            let v = tags.get(axis).cloned().unwrap_or(Value::Null);
            let column: ArrayRef = match ty {
                DataType::Int64 => Arc::new(Int64Array::from(vec![v.as_i64().unwrap_or(0); n])),
                DataType::Float64 => {
                    Arc::new(Float64Array::from(vec![v.as_f64().unwrap_or(0.0); n]))
                }
                DataType::Boolean => {
                    Arc::new(BooleanArray::from(vec![v.as_bool().unwrap_or(false); n]))
                }
                _ => {
                    let text = match &v {
                        Value::String(s) => s.clone(),
                        other => other.to_string(),
                    };
                    Arc::new(StringArray::from(vec![text; n]))
                }
            };
            columns.push(column);
        }
        columns.extend(batch.columns().iter().cloned());
        batches.push(RecordBatch::try_new(schema.clone(), columns).map_err(GatherError::Columns)?);
    }
    if batches.is_empty() {
        return Ok(RecordBatch::new_empty(schema));
    }
    arrow::compute::concat_batches(&schema, &batches).map_err(GatherError::Columns)
}

/// The axis columns of a gathered table (empty for any other table).
pub fn gathered_axes(batch: &RecordBatch) -> Vec<String> {
    batch
        .schema()
        .metadata()
        .get(AXES_KEY)
        .and_then(|s| serde_json::from_str(s).ok())
        .unwrap_or_default()
}

/// `batch` as CSV with a header row.
pub fn table_to_csv(batch: &RecordBatch) -> Result<Vec<u8>, ArtifactError> {
    let mut out = Vec::new();
    {
        let mut writer = arrow::csv::WriterBuilder::new().with_header(true).build(&mut out);
        writer.write(batch).map_err(ArtifactError::Csv)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::{Float64Array, ListArray, UInt32Array};
    use arrow::datatypes::{DataType, Field, Float64Type};
    use std::collections::HashMap;

    const T: ArtifactType = ArtifactType { name: "scores", form: Form::Table, version: 1 };

    fn table() -> RecordBatch {
        let list = ListArray::from_iter_primitive::<Float64Type, _, _>(vec![
            Some(vec![Some(1.0), Some(2.5)]),
            None,
            Some(vec![]),
        ]);
        let schema = Schema::new(vec![
            Field::new("id", DataType::UInt32, false),
            Field::new("score", DataType::Float64, false),
            Field::new("detail", list.data_type().clone(), true),
        ])
        .with_metadata(HashMap::from([("resolution".to_string(), "32".to_string())]));
        RecordBatch::try_new(
            Arc::new(schema),
            vec![
                Arc::new(UInt32Array::from(vec![0, 1, 2])),
                Arc::new(Float64Array::from(vec![0.5, f64::NAN, -1.0])),
                Arc::new(list),
            ],
        )
        .unwrap()
    }

    #[test]
    fn the_same_table_gives_the_same_bytes() {
        let a = table_to_parquet(&table(), &T).unwrap();
        let b = table_to_parquet(&table(), &T).unwrap();
        assert_eq!(a, b);
        // A table rebuilt from the decoded one (other buffers, same content) too.
        let (back, _) = parquet_to_table(a.clone()).unwrap();
        assert_eq!(table_to_parquet(&back, &T).unwrap(), a);
    }

    #[test]
    fn round_trips_with_metadata_and_type() {
        let bytes = table_to_parquet(&table(), &T).unwrap();
        let (back, found) = parquet_to_table(bytes.clone()).unwrap();
        assert_eq!(found.as_deref(), Some("scores"));
        assert_eq!(back.schema().metadata().get("resolution").map(String::as_str), Some("32"));
        assert_eq!(back.num_rows(), 3);
        assert_eq!(format!("{:?}", back.columns()), format!("{:?}", table().columns()));
        assert_eq!(back.schema(), table().schema());
        let other = ArtifactType { name: "meshes", form: Form::Table, version: 1 };
        assert!(matches!(decode(bytes, &other), Err(ArtifactError::WrongType { .. })));
    }

    #[test]
    fn the_writer_is_fixed() {
        let bytes = table_to_parquet(&table(), &T).unwrap();
        let reader = ParquetRecordBatchReaderBuilder::try_new(bytes::Bytes::from(bytes)).unwrap();
        let meta = reader.metadata().file_metadata();
        assert_eq!(meta.created_by(), Some(CREATED_BY));
        let kv = meta.key_value_metadata().unwrap();
        assert!(kv.iter().any(|k| k.key == VERSION_KEY && k.value.as_deref() == Some("1")));
        let column = reader.metadata().row_group(0).column(0);
        assert!(column.statistics().is_none());
        // The level is not stored in the file; the codec is.
        assert!(matches!(column.compression(), Compression::ZSTD(_)), "{:?}", column.compression());
    }

    #[test]
    fn columns_are_encoded_by_their_type_and_extreme_values_survive() {
        use arrow::array::{FixedSizeBinaryArray, Float32Array, Int64Array, StringArray};
        let floats = [0.0, -0.0, f32::MIN_POSITIVE / 2.0, f32::MAX, f32::NEG_INFINITY, f32::NAN];
        let rows = 6;
        let schema = Schema::new(vec![
            Field::new("id", DataType::UInt32, false),
            Field::new("delta", DataType::Int64, false),
            Field::new("x", DataType::Float32, false),
            Field::new("name", DataType::Utf8, false),
            Field::new("grid", DataType::FixedSizeBinary(2), false),
        ]);
        let batch = RecordBatch::try_new(
            Arc::new(schema),
            vec![
                Arc::new(UInt32Array::from(vec![u32::MAX, 0, u32::MAX, 1, 0x8000_0000, 7])),
                Arc::new(Int64Array::from(vec![i64::MIN, i64::MAX, 0, -1, i64::MAX, i64::MIN])),
                Arc::new(Float32Array::from(floats.to_vec())),
                Arc::new(StringArray::from(vec!["a", "b", "a", "a", "b", "a"])),
                Arc::new(
                    FixedSizeBinaryArray::try_from_iter((0..rows as u8).map(|i| [i, 255 - i]))
                        .unwrap(),
                ),
            ],
        )
        .unwrap();
        let bytes = table_to_parquet(&batch, &T).unwrap();
        let file = TableFile::from_bytes(bytes.clone()).unwrap();
        let back = file.read_all().unwrap();
        // Float values compared by their bits: -0.0 and NaN included.
        let bits = |b: &RecordBatch| -> Vec<u32> {
            let x = b.column(2).as_primitive::<arrow::datatypes::Float32Type>();
            x.values().iter().map(|v| v.to_bits()).collect()
        };
        assert_eq!(bits(&back), bits(&batch));
        for c in [0, 1, 3, 4] {
            assert_eq!(back.column(c), batch.column(c), "column {c}");
        }
        let reader = ParquetRecordBatchReaderBuilder::try_new(bytes::Bytes::from(bytes)).unwrap();
        let group = reader.metadata().row_group(0);
        let encodings = |c: usize| group.column(c).encodings().collect::<Vec<_>>();
        assert!(encodings(0).contains(&Encoding::DELTA_BINARY_PACKED), "{:?}", encodings(0));
        assert!(encodings(1).contains(&Encoding::DELTA_BINARY_PACKED), "{:?}", encodings(1));
        assert!(encodings(2).contains(&Encoding::BYTE_STREAM_SPLIT), "{:?}", encodings(2));
        assert!(encodings(3).contains(&Encoding::RLE_DICTIONARY), "{:?}", encodings(3));
        assert_eq!(encodings(4), [Encoding::PLAIN], "no dictionary for fixed-size binaries");
    }

    #[test]
    fn files_are_stored_as_they_are_and_forms_are_checked() {
        let png =
            ArtifactType { name: "figure", form: Form::File { extension: "png" }, version: 1 };
        let bytes = encode(&Artifact::File(vec![1, 2, 3]), &png).unwrap();
        assert_eq!(bytes, vec![1, 2, 3]);
        assert_eq!(decode(bytes, &png).unwrap(), Artifact::File(vec![1, 2, 3]));
        assert!(encode(&Artifact::File(vec![]), &T).is_err());
        assert!(encode(&Artifact::Table(table()), &png).is_err());
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        assert!(parquet_to_table(b"PAR1 not really".to_vec()).is_err());
        assert!(parquet_to_table(Vec::new()).is_err());
    }

    /// What the writer did before row groups were cut by size, for tables below that size:
    /// one `ArrowWriter` fed the whole table.
    fn plain_arrow_writer(batch: &RecordBatch) -> Vec<u8> {
        let mut out = Vec::new();
        let mut w = ArrowWriter::try_new(
            &mut out,
            batch.schema(),
            Some(writer_properties(&T, &batch.schema())),
        )
        .unwrap();
        w.write(batch).unwrap();
        w.close().unwrap();
        out
    }

    /// `rows` lists of `len(i)` float triples plus an id: a meshes-like table.
    fn triples_table(rows: usize, len: impl Fn(usize) -> usize) -> RecordBatch {
        use arrow::array::{FixedSizeListArray, Float32Array};
        use arrow::buffer::OffsetBuffer;
        let lengths: Vec<usize> = (0..rows).map(&len).collect();
        let total: usize = lengths.iter().sum();
        let values = Float32Array::from_iter_values(
            (0..total * 3).map(|i| ((i as u64).wrapping_mul(2_654_435_761) % 10_007) as f32 / 7.0),
        );
        let item = Arc::new(Field::new_list_field(DataType::Float32, false));
        let triples = FixedSizeListArray::try_new(item, 3, Arc::new(values), None).unwrap();
        let field = Arc::new(Field::new_list_field(triples.data_type().clone(), false));
        let list =
            ListArray::try_new(field, OffsetBuffer::from_lengths(lengths), Arc::new(triples), None)
                .unwrap();
        let schema = Schema::new(vec![
            Field::new("id", DataType::UInt32, false),
            Field::new("vertices", list.data_type().clone(), false),
        ])
        .with_metadata(HashMap::from([("resolution".to_string(), "32".to_string())]));
        RecordBatch::try_new(
            Arc::new(schema),
            vec![Arc::new(UInt32Array::from_iter_values(0..rows as u32)), Arc::new(list)],
        )
        .unwrap()
    }

    fn encode_in_batches(batch: &RecordBatch, sizes: &[usize]) -> Vec<u8> {
        let mut encoder = TableEncoder::new(Vec::new(), batch.schema(), &T).unwrap();
        let mut at = 0;
        for size in sizes.iter().cycle() {
            if at >= batch.num_rows() {
                break;
            }
            let n = (*size).min(batch.num_rows() - at);
            encoder.write(&batch.slice(at, n)).unwrap();
            at += n;
        }
        encoder.finish().unwrap()
    }

    #[test]
    fn tables_below_the_row_group_size_keep_their_bytes() {
        // One group, several groups by row count, and an empty table: the bytes a plain
        // `ArrowWriter` gave, so the digests of existing artifacts do not change.
        let flat = RecordBatch::try_new(
            Arc::new(Schema::new(vec![Field::new("x", DataType::UInt32, false)])),
            vec![Arc::new(UInt32Array::from_iter_values((0..150_000u32).map(|i| i % 1000)))],
        )
        .unwrap();
        for batch in [table(), flat.clone(), table().slice(0, 0), triples_table(300, |i| i % 50)] {
            assert_eq!(table_to_parquet(&batch, &T).unwrap(), plain_arrow_writer(&batch));
        }
        let file = TableFile::from_bytes(table_to_parquet(&flat, &T).unwrap()).unwrap();
        assert_eq!(file.num_row_groups(), 3);
    }

    #[test]
    fn streamed_batches_give_the_bytes_of_the_whole_table() {
        // About 27 MB of triples: two row groups by size.
        let batch = triples_table(900, |i| 2000 + (i * 37) % 1500);
        assert!(row_sizes(&batch).iter().sum::<u64>() > ROW_GROUP_BYTES);
        let whole = table_to_parquet(&batch, &T).unwrap();
        for sizes in [&[1usize][..], &[7, 1, 300], &[64], &[899, 1]] {
            assert_eq!(encode_in_batches(&batch, sizes), whole, "batches of {sizes:?}");
        }
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        assert_eq!(pool(1).install(|| table_to_parquet(&batch, &T).unwrap()), whole);
        assert_eq!(pool(2).install(|| encode_in_batches(&batch, &[13])), whole);

        // Row groups end at the row where the sizes reach the limit; each reads back alone.
        let file = TableFile::from_bytes(whole).unwrap();
        assert_eq!(file.num_row_groups(), 2);
        let sizes = row_sizes(&batch);
        let mut acc = 0;
        let first = sizes.iter().position(|s| {
            acc += s;
            acc >= ROW_GROUP_BYTES
        });
        let first = first.unwrap() + 1;
        let a = file.row_group(0).unwrap();
        let b = file.row_group(1).unwrap();
        assert_eq!(a.num_rows(), first);
        assert_eq!(a, batch.slice(0, first).with_schema(file.schema().clone()).unwrap());
        assert_eq!(b.num_rows(), 900 - first);
        assert_eq!(
            file.read_all().unwrap(),
            batch.clone().with_schema(file.schema().clone()).unwrap()
        );
        assert_eq!(file.schema().metadata().get("resolution").map(String::as_str), Some("32"));
    }

    #[test]
    fn batches_of_other_columns_are_refused() {
        let mut encoder = TableEncoder::new(Vec::new(), table().schema(), &T).unwrap();
        let err = encoder.write(&table().project(&[0, 1]).unwrap()).unwrap_err();
        assert!(matches!(err, ArtifactError::WrongBatch { .. }), "{err}");
        assert!(err.to_string().contains("score: Float64"), "{err}");
    }

    #[test]
    fn large_and_view_layouts_read_as_plain_ones() {
        use arrow::array::{LargeListArray, LargeStringArray, StringViewArray};
        let plain = table();
        let list = plain.column(2).as_list::<i32>();
        let large = LargeListArray::try_new(
            Arc::new(Field::new_list_field(DataType::Float64, true)),
            arrow::buffer::OffsetBuffer::new(
                list.offsets().iter().map(|&o| o as i64).collect::<Vec<_>>().into(),
            ),
            Arc::clone(list.values()),
            list.nulls().cloned(),
        )
        .unwrap();
        let names = ["a", "bb", "ccc"];
        let foreign = RecordBatch::try_new(
            Arc::new(Schema::new(vec![
                Field::new("detail", large.data_type().clone(), true),
                Field::new("big", DataType::LargeUtf8, false),
                Field::new("view", DataType::Utf8View, false),
            ])),
            vec![
                Arc::new(large),
                Arc::new(LargeStringArray::from_iter_values(names)),
                Arc::new(StringViewArray::from_iter_values(names)),
            ],
        )
        .unwrap();
        let file = TableFile::from_bytes(plain_arrow_writer(&foreign)).unwrap();
        let back = file.read_all().unwrap();
        assert_eq!(back.schema().field(0).data_type(), plain.schema().field(2).data_type());
        assert_eq!(back.column(0).as_ref(), plain.column(2).as_ref());
        for c in [1, 2] {
            assert_eq!(back.schema().field(c).data_type(), &DataType::Utf8);
            let text = back.column(c).as_string::<i32>();
            assert_eq!(text.iter().flatten().collect::<Vec<_>>(), names);
        }
        assert_eq!(file.type_name(), Some("scores"));
    }

    #[test]
    fn files_read_like_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.parquet");
        let batch = triples_table(500, |i| 3000 + i);
        let bytes = table_to_parquet(&batch, &T).unwrap();
        std::fs::write(&path, &bytes).unwrap();
        let from_file = TableFile::open(File::open(&path).unwrap()).unwrap();
        let from_bytes = TableFile::from_bytes(bytes).unwrap();
        assert!(from_file.num_row_groups() > 1);
        for g in 0..from_file.num_row_groups() {
            assert_eq!(from_file.row_group(g).unwrap(), from_bytes.row_group(g).unwrap());
        }
        assert_eq!(from_file.read_all().unwrap(), from_bytes.read_all().unwrap());
    }

    #[test]
    fn gathering_adds_typed_axis_columns_and_names_them() {
        use serde_json::json;
        use std::collections::BTreeMap;
        let t = table().project(&[0, 1]).unwrap();
        let a = BTreeMap::from([("seed".to_string(), json!(3)), ("w".to_string(), json!("w4"))]);
        let b = BTreeMap::from([("seed".to_string(), json!(10)), ("w".to_string(), json!("w2"))]);
        let g = gather_tables(&[(&a, &t), (&b, &t)]).unwrap();
        assert_eq!(g.num_rows(), 6);
        assert_eq!(gathered_axes(&g), ["seed", "w"]);
        assert_eq!(g.schema().field(0).data_type(), &DataType::Int64);
        assert_eq!(g.schema().field(1).data_type(), &DataType::Utf8);
        assert_eq!(g.schema().field(2).name(), "id");
        assert_eq!(g.schema().metadata().get("resolution").map(String::as_str), Some("32"));
        let seeds = g.column(0).as_any().downcast_ref::<arrow::array::Int64Array>().unwrap();
        assert_eq!(seeds.values(), &[3, 3, 3, 10, 10, 10]);
        // Mixed numbers are floats; an axis named like a column is refused.
        let c = BTreeMap::from([("seed".to_string(), json!(0.5)), ("w".to_string(), json!("x"))]);
        let g = gather_tables(&[(&a, &t), (&c, &t)]).unwrap();
        assert_eq!(g.schema().field(0).data_type(), &DataType::Float64);
        let clash = BTreeMap::from([("score".to_string(), json!(1))]);
        assert!(matches!(gather_tables(&[(&clash, &t)]), Err(GatherError::Clash(_))));
        // The gathered table goes through Parquet with its axes.
        let bytes = table_to_parquet(&g, &T).unwrap();
        let (back, _) = parquet_to_table(bytes).unwrap();
        assert_eq!(gathered_axes(&back), ["seed", "w"]);
    }

    #[test]
    fn flat_tables_become_csv() {
        let t = table();
        let flat = t.project(&[0, 1]).unwrap();
        let csv = String::from_utf8(table_to_csv(&flat).unwrap()).unwrap();
        assert!(csv.starts_with("id,score\n0,0.5\n"), "{csv}");
    }
}
