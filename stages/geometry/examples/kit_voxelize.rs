//! Voxelize every mesh of a folder (the KIT object models) and write the grids as JSON for
//! `fixtures/kit_voxelize_trimesh.py`, which compares them with trimesh's
//! `voxelized(pitch).fill()` on the same normalization.
//!
//! `cargo run --release -p geometry --example kit_voxelize -- FOLDER OUT.json [RESOLUTION]`

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use geometry::load::{find_files, load_mesh};
use geometry::voxelize::{voxelize, VoxelizeConfig};
use rayon::prelude::*;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let folder = PathBuf::from(args.get(1).map(String::as_str).unwrap_or("../shared/data/kit"));
    let out = PathBuf::from(args.get(2).map(String::as_str).unwrap_or("kit_voxels.json"));
    let resolution: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(32);
    let config = VoxelizeConfig { resolution, margin: 1 };
    let files = find_files(&folder).unwrap_or_else(|e| panic!("{e}"));
    let start = Instant::now();
    let loaded: Vec<_> = files.par_iter().map(|p| load_mesh(p)).collect();
    let load_seconds = start.elapsed().as_secs_f64();
    let errors: Vec<String> =
        loaded.iter().filter_map(|r| r.as_ref().err().map(|e| e.to_string())).collect();
    let start = Instant::now();
    let grids: Vec<_> =
        loaded.par_iter().filter_map(|m| m.as_ref().ok()).map(|m| voxelize(m, &config)).collect();
    let voxelize_seconds = start.elapsed().as_secs_f64();
    let names: Vec<String> = files
        .iter()
        .zip(&loaded)
        .filter(|(_, m)| m.is_ok())
        .map(|(p, _)| p.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    let objects: Vec<serde_json::Value> = names
        .iter()
        .zip(&grids)
        .map(|(name, g)| {
            let mut bytes = vec![0u8; g.as_slice().len().div_ceil(8)];
            for (i, &b) in g.as_slice().iter().enumerate() {
                bytes[i / 8] |= (b as u8) << (i % 8);
            }
            let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
            serde_json::json!({ "name": name, "occupancy": hex })
        })
        .collect();
    let doc = serde_json::json!({ "resolution": resolution, "margin": 1, "objects": objects });
    std::fs::File::create(&out).unwrap().write_all(doc.to_string().as_bytes()).unwrap();
    let report = serde_json::json!({
        "files": files.len(),
        "loaded": grids.len(),
        "errors": errors,
        "load_seconds": load_seconds,
        "voxelize_seconds": voxelize_seconds,
        "threads": rayon::current_num_threads(),
        "out": out,
    });
    println!("{report}");
}
