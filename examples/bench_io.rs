//! Stage hand-off I/O: write and read MB/s of artifact tables (voxels, meshes, scores) through
//! the engine's Parquet writer and reader, and through the artifact readers into the stages'
//! structs. `tools/bench_handoff.py` runs it beside pyarrow on the same files:
//!
//! `cargo run --release --example bench_io -- FILE…` prints one JSON object: per file, the
//! table's size in Arrow buffers (the values, as `engine::artifact::row_sizes` counts them), the
//! file size, and the best of 5 of: `write` (Arrow table → Parquet bytes), `read` (Parquet
//! bytes → Arrow table) and `read_structs` (→ `Voxels` / `Vec<(u32, Mesh)>` / scores), each in
//! seconds and MB/s (10⁶ bytes of the Arrow size per second).

use std::time::Instant;

use engine::artifact::{row_sizes, table_to_parquet, TableFile};
use serde_json::{json, Value};
use stages::artifacts::voxels::Voxels;
use stages::artifacts::{meshes, scores, MESHES, SCORES, VOXELS};

// The allocator and setting of the `pipeline` binary (src/main.rs), in which stages do this I/O.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn retain_freed_memory() {
    // SAFETY: a plain setter of a process-wide allocator option (15: `mi_option_purge_delay`).
    unsafe { libmimalloc_sys::mi_option_set(15, -1) };
}

fn best<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..runs {
        let t = Instant::now();
        let out = f();
        best = best.min(t.elapsed().as_secs_f64());
        last = Some(out);
    }
    (best, last.expect("at least one run"))
}

fn main() {
    retain_freed_memory();
    let files: Vec<String> = std::env::args().skip(1).collect();
    let mut out = serde_json::Map::new();
    for path in &files {
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let table = TableFile::from_bytes(bytes.clone()).unwrap().read_all().unwrap();
        let arrow_bytes: u64 = row_sizes(&table).iter().sum();
        let mb = arrow_bytes as f64 / 1e6;
        let kind = if table.column_by_name("occupancy").is_some()
            || table.column_by_name("density").is_some()
        {
            "voxels"
        } else if table.column_by_name("vertices").is_some() {
            "meshes"
        } else {
            "scores"
        };
        let ty = match kind {
            "voxels" => VOXELS,
            "meshes" => MESHES,
            _ => SCORES,
        };
        let (write, encoded) = best(5, || table_to_parquet(&table, &ty).unwrap());
        let (read, _) =
            best(5, || TableFile::from_bytes(bytes.clone()).unwrap().read_all().unwrap());
        let (read_structs, rows) = best(5, || {
            let t = TableFile::from_bytes(bytes.clone()).unwrap().read_all().unwrap();
            match kind {
                "voxels" => Voxels::from_table(&t).unwrap().len(),
                "meshes" => meshes::from_table(&t).unwrap().len(),
                _ => scores::from_table(&t).unwrap().len(),
            }
        });
        let rate = |s: f64| json!({ "seconds": s, "mb_per_s": mb / s });
        out.insert(
            path.clone(),
            json!({
                "kind": kind,
                "rows": rows,
                "arrow_mb": mb,
                "file_mb": bytes.len() as f64 / 1e6,
                "our_file_mb": encoded.len() as f64 / 1e6,
                "row_groups": TableFile::from_bytes(encoded).unwrap().num_row_groups(),
                "write": rate(write),
                "read": rate(read),
                "read_structs": rate(read_structs),
            }),
        );
    }
    println!("{}", Value::Object(out));
}
