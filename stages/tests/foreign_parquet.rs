//! Tables written by other tools (pyarrow, polars, DuckDB, fastparquet), one per codec and
//! layout, read through the engine's reader and the artifacts' readers: the fixtures and their
//! contents (`expected.json`) come from `tools/make_parquet_fixtures.py`.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use arrow::array::{Array, AsArray};
use arrow::record_batch::RecordBatch;
use engine::artifact::TableFile;
use geometry::Mesh;
use serde_json::Value;
use stages::artifacts::voxels::{unpack_bits, Voxels};
use stages::artifacts::{meshes, scores};

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/parquet")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(dir().join("expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn open(name: &str) -> TableFile {
    let file = std::fs::File::open(dir().join(name)).unwrap();
    TableFile::open(file).unwrap_or_else(|e| panic!("{name}: {e:?}"))
}

/// The codec names of every column chunk, as the footer stores them.
fn codecs(file: &TableFile) -> BTreeSet<String> {
    use parquet::basic::Compression as C;
    let meta = file.parquet_metadata();
    let mut out = BTreeSet::new();
    for g in meta.row_groups() {
        for c in g.columns() {
            out.insert(
                match c.compression() {
                    C::UNCOMPRESSED => "UNCOMPRESSED",
                    C::SNAPPY => "SNAPPY",
                    C::GZIP(_) => "GZIP",
                    C::LZO => "LZO",
                    C::BROTLI(_) => "BROTLI",
                    C::LZ4 => "LZ4",
                    C::ZSTD(_) => "ZSTD",
                    C::LZ4_RAW => "LZ4_RAW",
                }
                .to_string(),
            );
        }
    }
    out
}

fn u32s(v: &Value) -> Vec<u32> {
    v.as_array().unwrap().iter().map(|x| x.as_u64().unwrap() as u32).collect()
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

fn triples<T>(v: &Value, f: impl Fn(&Value) -> T) -> Vec<[T; 3]> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|t| {
            let t = t.as_array().unwrap();
            [f(&t[0]), f(&t[1]), f(&t[2])]
        })
        .collect()
}

fn expected_meshes(e: &Value) -> Vec<(u32, Mesh)> {
    let m = &e["meshes"];
    let ids = u32s(&m["id"]);
    ids.iter()
        .enumerate()
        .map(|(i, id)| {
            let vertices = triples(&m["vertices"][i], |x| x.as_f64().unwrap() as f32);
            let faces = triples(&m["faces"][i], |x| x.as_u64().unwrap() as u32);
            (*id, Mesh { vertices, faces })
        })
        .collect()
}

fn strings(column: &dyn Array) -> Vec<Option<String>> {
    column.as_string::<i32>().iter().map(|s| s.map(str::to_string)).collect()
}

fn expected_strings(v: &Value) -> Vec<Option<String>> {
    v.as_array().unwrap().iter().map(|s| s.as_str().map(str::to_string)).collect()
}

/// Reads `batch` as the artifact `table` and compares it with the expected content; the error
/// of the reader when it refuses the table.
fn check(table: &str, batch: &RecordBatch, e: &Value, name: &str) -> Result<(), String> {
    match table {
        "scores" => {
            let got = scores::from_table(batch).map_err(|x| x.to_string())?;
            let s = &e["scores"];
            let want: Vec<(u32, f64)> = u32s(&s["id"]).into_iter().zip(f64s(&s["score"])).collect();
            assert_eq!(got, want, "{name}");
            if let Some(reason) = batch.column_by_name("reason") {
                assert_eq!(strings(reason.as_ref()), expected_strings(&s["reason"]), "{name}");
            }
        }
        "meshes" => {
            let got = meshes::from_table(batch).map_err(|x| x.to_string())?;
            assert_eq!(got, expected_meshes(e), "{name}");
            let names = meshes::names(batch).expect("a name column");
            let want: Vec<String> =
                expected_strings(&e["meshes"]["name"]).into_iter().flatten().collect();
            assert_eq!(names, want, "{name}");
        }
        "voxels" => {
            let got = Voxels::from_table(batch).map_err(|x| x.to_string())?;
            let v = &e["voxels"];
            let n = v["resolution"].as_u64().unwrap() as usize;
            let Voxels::Occupancy { resolution, grids } = got else {
                panic!("{name}: not occupancy")
            };
            assert_eq!(resolution, n, "{name}");
            let ids: Vec<u32> = grids.iter().map(|(id, _)| *id).collect();
            assert_eq!(ids, u32s(&v["id"]), "{name}");
            for ((_, grid), hex) in grids.iter().zip(v["occupancy_hex"].as_array().unwrap()) {
                let hex = hex.as_str().unwrap();
                let bytes: Vec<u8> = (0..hex.len() / 2)
                    .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap())
                    .collect();
                assert_eq!(grid.as_slice(), unpack_bits(&bytes, n * n * n).as_slice(), "{name}");
            }
        }
        "density" => {
            let got = Voxels::from_table(batch).map_err(|x| x.to_string())?;
            let d = &e["density"];
            let Voxels::Density { resolution, grids } = got else { panic!("{name}: not density") };
            assert_eq!(resolution, d["resolution"].as_u64().unwrap() as usize, "{name}");
            assert_eq!(grids.iter().map(|(id, _)| *id).collect::<Vec<_>>(), u32s(&d["id"]));
            for ((_, grid), want) in grids.iter().zip(d["density"].as_array().unwrap()) {
                let want: Vec<f32> = f64s(want).into_iter().map(|x| x as f32).collect();
                assert_eq!(grid.as_slice(), want.as_slice(), "{name}");
            }
        }
        other => panic!("{name}: unknown table {other}"),
    }
    Ok(())
}

#[test]
fn every_fixture_reads_whole_and_by_row_group() {
    let e = expected();
    let files = e["files"].as_object().unwrap();
    let on_disk: BTreeSet<String> = std::fs::read_dir(dir())
        .unwrap()
        .map(|f| f.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".parquet"))
        .collect();
    assert_eq!(
        on_disk,
        files.keys().cloned().collect::<BTreeSet<_>>(),
        "expected.json lists every file"
    );
    let mut all_codecs = BTreeSet::new();
    let mut several_groups = 0;
    for (name, info) in files {
        let file = open(name);
        let stored = codecs(&file);
        let claimed: BTreeSet<String> = info["stored_codecs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_str().unwrap().to_string())
            .collect();
        assert_eq!(stored, claimed, "{name}: codecs in the footer");
        all_codecs.extend(stored);
        assert_eq!(file.type_name(), None, "{name}: other tools write no type tag");
        let table = info["table"].as_str().unwrap();
        let whole = file.read_all().unwrap_or_else(|x| panic!("{name}: {x:?}"));
        // Row group by row group, the same rows.
        let parts: Vec<RecordBatch> =
            (0..file.num_row_groups()).map(|g| file.row_group(g).unwrap()).collect();
        if parts.len() > 1 {
            several_groups += 1;
        }
        let joined = arrow::compute::concat_batches(file.schema(), &parts).unwrap();
        assert_eq!(joined, whole, "{name}: row groups");
        let result = check(table, &whole, &e, name);
        match info.get("error") {
            None => result.unwrap_or_else(|x| panic!("{name}: refused: {x}")),
            Some(words) => {
                let message = result.expect_err(name);
                for w in words.as_array().unwrap() {
                    let w = w.as_str().unwrap();
                    assert!(message.contains(w), "{name}: `{message}` does not name {w}");
                }
            }
        }
    }
    let want: BTreeSet<String> =
        ["BROTLI", "GZIP", "LZ4", "LZ4_RAW", "SNAPPY", "UNCOMPRESSED", "ZSTD"]
            .iter()
            .map(|s| s.to_string())
            .collect();
    assert_eq!(all_codecs, want, "every codec");
    assert!(several_groups >= 5, "only {several_groups} files with several row groups");
}

#[test]
fn fixtures_cover_every_writer_codec_and_layout() {
    let e = expected();
    let files = e["files"].as_object().unwrap();
    let has = |writer: &str, table: &str, codec: &str| {
        files.values().any(|i| {
            i["writer"] == writer
                && i["table"] == table
                && i["codec"] == codec
                && i.get("layout").is_none()
        })
    };
    for writer in ["pyarrow", "polars", "duckdb"] {
        for table in ["scores", "meshes", "voxels"] {
            for codec in ["snappy", "gzip", "lz4", "brotli", "zstd", "none"] {
                assert!(has(writer, table, codec), "no {writer} {table} with {codec}");
            }
        }
    }
    let layouts: BTreeSet<&str> =
        files.values().filter_map(|i| i.get("layout").and_then(Value::as_str)).collect();
    for l in [
        "scores-plain",
        "meshes-plain",
        "meshes-rowgroups",
        "meshes-large",
        "meshes-v2",
        "meshes-bss",
        "voxels-binary",
        "voxels-large-binary",
        "density",
        "density-rowgroups-plain",
    ] {
        assert!(layouts.contains(l), "no layout {l}");
    }
    // The large layouts arrive as plain lists: they were large in the file (pyarrow's and
    // polars' embedded Arrow schema says `large_list`), and DuckDB's have plain inner lists.
    for name in ["pyarrow-meshes-large.parquet", "polars-meshes-zstd.parquet"] {
        let file = open(name);
        let kv = file.parquet_metadata().file_metadata().key_value_metadata().unwrap();
        let schema = kv.iter().find(|kv| kv.key == "ARROW:schema").unwrap();
        assert!(schema.value.is_some(), "{name}");
        assert!(matches!(file.schema().field(1).data_type(), arrow::datatypes::DataType::List(_)));
    }
    let duckdb = open("duckdb-meshes-zstd.parquet");
    let arrow::datatypes::DataType::List(inner) = duckdb.schema().field(1).data_type() else {
        panic!("not a list")
    };
    assert!(matches!(inner.data_type(), arrow::datatypes::DataType::List(_)));
}
