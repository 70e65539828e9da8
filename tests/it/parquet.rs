//! Tables written by other tools reach the stages through `pipeline exec`: every codec and
//! layout of `tests/fixtures/parquet/` (made by `tools/make_parquet_fixtures.py`).

use std::path::{Path, PathBuf};

use arrow::array::AsArray;
use arrow::datatypes::UInt32Type;
use serde_json::Value;

use crate::support::{read_table, Project};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/parquet")
}

fn files(table: &str, refused: bool) -> Vec<String> {
    let text = std::fs::read_to_string(fixtures().join("expected.json")).unwrap();
    let e: Value = serde_json::from_str(&text).unwrap();
    e["files"]
        .as_object()
        .unwrap()
        .iter()
        .filter(|(_, i)| i["table"] == table && i.get("error").is_some() == refused)
        .map(|(n, _)| n.clone())
        .collect()
}

/// `pipeline exec KIND --input PORT=<fixture> --out <name>`.
fn exec(p: &Project, kind: &str, port: &str, fixture: &str, out: &str) -> crate::support::Run {
    let input = format!("{port}={}", fixtures().join(fixture).display());
    p.run(&["exec", kind, "--input", &input, "--out", out])
}

#[test]
fn remesh_reads_every_voxels_fixture_to_the_same_bytes() {
    let p = Project::new();
    let names = files("voxels", false);
    assert!(names.len() >= 20, "{names:?}");
    let mut first: Option<Vec<u8>> = None;
    for (i, name) in names.iter().enumerate() {
        let out = format!("o{i}");
        exec(&p, "remesh", "voxels", name, &out).ok();
        let bytes = std::fs::read(p.join(&out).join("meshes.parquet")).unwrap();
        match &first {
            None => {
                let t = read_table(&p.join(&out).join("meshes.parquet"));
                let ids = t.column_by_name("id").unwrap().as_primitive::<UInt32Type>();
                assert_eq!(ids.values().to_vec(), vec![0, 10, 20]);
                first = Some(bytes);
            }
            Some(f) => assert!(f == &bytes, "{name} gives other meshes than {}", names[0]),
        }
    }
}

#[test]
fn components_reads_every_meshes_fixture_to_the_same_bytes() {
    let p = Project::new();
    let names = files("meshes", false);
    assert!(names.len() >= 20, "{names:?}");
    let mut first: Option<Vec<u8>> = None;
    for (i, name) in names.iter().enumerate() {
        let out = format!("o{i}");
        exec(&p, "components", "meshes", name, &out).ok();
        let path = p.join(&out).join("scores.parquet");
        let bytes = std::fs::read(&path).unwrap();
        match &first {
            None => {
                let t = read_table(&path);
                let c = t.column_by_name("components").unwrap().as_primitive::<UInt32Type>();
                // A tetrahedron, an empty mesh, another tetrahedron.
                assert_eq!(c.values().to_vec(), vec![1, 0, 1]);
                first = Some(bytes);
            }
            Some(f) => assert!(f == &bytes, "{name} gives other scores than {}", names[0]),
        }
    }
}

#[test]
fn summary_reads_every_scores_fixture() {
    let p = Project::new();
    let names = files("scores", false);
    assert!(names.len() >= 20, "{names:?}");
    for (i, name) in names.iter().enumerate() {
        let input = format!("s={}", fixtures().join(name).display());
        let out = format!("o{i}");
        p.run(&["exec", "summary", "--input", &input, "--set", "reference=s", "--out", &out]).ok();
        let t = read_table(&p.join(&out).join("summary.parquet"));
        let n = t.column_by_name("n").unwrap().as_primitive::<arrow::datatypes::Int64Type>();
        assert_eq!(n.value(0), 5, "{name}");
        let mean =
            t.column_by_name("mean").unwrap().as_primitive::<arrow::datatypes::Float64Type>();
        assert!((mean.value(0) - 0.7).abs() < 1e-12, "{name}");
    }
}

#[test]
fn nulls_where_values_are_needed_are_refused_with_column_and_row() {
    let p = Project::new();
    let r = exec(&p, "components", "meshes", "pyarrow-meshes-null.parquet", "a");
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(r.stderr.contains("input `meshes`: row 1 (id 2): vertices: null list"), "{}", r.stderr);
    let r = exec(&p, "components", "meshes", "pyarrow-meshes-null-coordinate.parquet", "b");
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(r.stderr.contains("row 2 (id 4): vertices: null coordinate"), "{}", r.stderr);
    let r = exec(&p, "remesh", "voxels", "pyarrow-voxels-null-id.parquet", "c");
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(r.stderr.contains("input `voxels`: row 1: id is null"), "{}", r.stderr);
    for out in ["a", "b", "c"] {
        assert!(
            !p.join(out).join("meshes.parquet").exists()
                && !p.join(out).join("scores.parquet").exists()
        );
    }
}
