//! Time remesh + components on 567 32³ volumes of the CSG prior, against scikit-image +
//! trimesh on the same volumes, side by side in one run:
//! `cargo run --release -p geometry --example bench_remesh -- [COUNT] [PYTHON]`.
//!
//! The volumes are written to a temporary raw file (u8, x fastest) that an embedded Python
//! script reads; it runs `skimage.measure.marching_cubes(pad(v, 1), 0.5, method='lewiner')`,
//! `trimesh.smoothing.filter_laplacian(lamb=0.5, iterations=3)` and `body_count`, single
//! threaded, timing each phase in CPU seconds. Our side runs marching cubes, 3 smoothing passes
//! and mesh components on a 1-thread and on a 2-thread rayon pool. Prints one JSON object with
//! both timings, the ratios and the number of volumes whose V, F or components differ.

use std::io::Write;
use std::process::Command;
use std::time::Instant;

use geometry::components::mesh_components;
use geometry::csg::{objects, CsgConfig};
use geometry::marching_cubes::marching_cubes;
use geometry::smoothing::{laplacian_smooth, LaplacianParams};
use geometry::{Grid, Mesh};
use rayon::prelude::*;

const PYTHON: &str = r#"
import json, sys, time, numpy as np
import skimage, skimage.measure as skm, trimesh, trimesh.smoothing
path, count, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
vols = np.fromfile(path, dtype=np.uint8).reshape(count, n, n, n)  # [z, y, x]
t_mc = t_smooth = t_cc = 0.0
rows = []
for v in vols:
    v = np.pad(v.transpose(2, 1, 0).astype(np.float32), 1)
    t0 = time.process_time()
    verts, faces, _, _ = skm.marching_cubes(v, 0.5, method='lewiner')
    t1 = time.process_time()
    m = trimesh.Trimesh(verts, faces, process=False)
    trimesh.smoothing.filter_laplacian(m, lamb=0.5, iterations=3)
    t2 = time.process_time()
    cc = trimesh.Trimesh(verts, faces, process=False).body_count
    t3 = time.process_time()
    t_mc += t1 - t0; t_smooth += t2 - t1; t_cc += t3 - t2
    rows.append([len(verts), len(faces), int(cc)])
versions = dict(skimage=skimage.__version__, trimesh=trimesh.__version__)
print(json.dumps(dict(marching_cubes=t_mc, smoothing=t_smooth, components=t_cc, rows=rows, versions=versions)))
"#;

#[path = "../../../examples/common/cpu.rs"]
mod cpu;
use cpu::cpu_seconds;

struct Timing {
    marching_cubes: f64,
    smoothing: f64,
    components: f64,
    total: f64,
    cpu: [f64; 3],
    rows: Vec<[usize; 3]>,
}

/// Every phase over all volumes; phases are timed separately, each parallel over volumes.
fn ours(grids: &[Grid<f32>]) -> Timing {
    let params = LaplacianParams::default();
    let c0 = cpu_seconds();
    let start = Instant::now();
    let mut meshes: Vec<Mesh> = grids.par_iter().map(|g| marching_cubes(g, 0.5, 1)).collect();
    let t_mc = start.elapsed().as_secs_f64();
    let c1 = cpu_seconds();
    let rows_raw: Vec<[usize; 2]> =
        meshes.iter().map(|m| [m.vertices.len(), m.faces.len()]).collect();
    let start = Instant::now();
    meshes.par_iter_mut().for_each(|m| laplacian_smooth(m, &params));
    let t_smooth = start.elapsed().as_secs_f64();
    let c2 = cpu_seconds();
    let start = Instant::now();
    let comps: Vec<usize> = meshes.par_iter().map(mesh_components).collect();
    let t_cc = start.elapsed().as_secs_f64();
    let c3 = cpu_seconds();
    let rows = rows_raw.iter().zip(&comps).map(|(r, &c)| [r[0], r[1], c]).collect();
    Timing {
        marching_cubes: t_mc,
        smoothing: t_smooth,
        components: t_cc,
        total: t_mc + t_smooth + t_cc,
        cpu: [c1 - c0, c2 - c1, c3 - c2],
        rows,
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let count: u32 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(567);
    let python = args.get(2).cloned().unwrap_or_else(|| "python3".to_string());
    let n = 32;
    let ids: Vec<u32> = (0..count).collect();
    let occupancy = objects(&CsgConfig { resolution: n, ..CsgConfig::default() }, 7, &ids);
    let grids: Vec<Grid<f32>> = occupancy
        .iter()
        .map(|g| {
            Grid::from_vec(n, g.as_slice().iter().map(|&b| f32::from(u8::from(b))).collect())
                .unwrap()
        })
        .collect();

    let pool = |t| rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap();
    // Warm up once (page faults, allocator), then measure.
    pool(1).install(|| ours(&grids[..grids.len().min(16)]));
    let one = pool(1).install(|| ours(&grids));
    let two = pool(2).install(|| ours(&grids));
    assert_eq!(one.rows, two.rows, "thread count changed the results");

    let dir = std::env::temp_dir().join(format!("bench_remesh_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let raw = dir.join("volumes.u8");
    let script = dir.join("peer.py");
    let mut file = std::fs::File::create(&raw).unwrap();
    for g in &occupancy {
        let bytes: Vec<u8> = g.as_slice().iter().map(|&b| u8::from(b)).collect();
        file.write_all(&bytes).unwrap();
    }
    std::fs::write(&script, PYTHON).unwrap();
    let out = Command::new(&python)
        .arg(&script)
        .arg(&raw)
        .arg(count.to_string())
        .arg(n.to_string())
        .env("OMP_NUM_THREADS", "1")
        .env("OPENBLAS_NUM_THREADS", "1")
        .env("MKL_NUM_THREADS", "1")
        .output();
    let _ = std::fs::remove_dir_all(&dir);
    let peer: Option<serde_json::Value> = match out {
        Ok(o) if o.status.success() => serde_json::from_slice(&o.stdout).ok(),
        Ok(o) => {
            eprintln!("peer failed: {}", String::from_utf8_lossy(&o.stderr));
            None
        }
        Err(e) => {
            eprintln!("cannot run {python}: {e}");
            None
        }
    };
    let timing = |t: &Timing| {
        serde_json::json!({
            "wall": {
                "marching_cubes": t.marching_cubes, "smoothing": t.smoothing,
                "components": t.components, "total": t.total,
            },
            "cpu": {
                "marching_cubes": t.cpu[0], "smoothing": t.cpu[1], "components": t.cpu[2],
                "total": t.cpu.iter().sum::<f64>(),
            },
        })
    };
    let mut report = serde_json::json!({
        "bench": "remesh",
        "volumes": count,
        "resolution": n,
        "data": "csg_prior seed 7",
        "ours_1_thread_seconds": timing(&one),
        "ours_2_threads_seconds": timing(&two),
        "mean_faces": one.rows.iter().map(|r| r[1]).sum::<usize>() as f64 / count as f64,
    });
    if let Some(p) = peer {
        let f = |k: &str| p[k].as_f64().unwrap_or(f64::NAN);
        let peer_total = f("marching_cubes") + f("smoothing") + f("components");
        let rows: Vec<[usize; 3]> = p["rows"]
            .as_array()
            .map(|a| {
                a.iter().map(|r| [0, 1, 2].map(|k| r[k].as_u64().unwrap_or(0) as usize)).collect()
            })
            .unwrap_or_default();
        let differ = rows.iter().zip(&one.rows).filter(|(a, b)| a != b).count();
        report["peer_cpu_seconds"] = serde_json::json!({
            "marching_cubes": f("marching_cubes"), "smoothing": f("smoothing"),
            "components": f("components"), "total": peer_total,
        });
        let one_cpu: f64 = one.cpu.iter().sum();
        report["speedup_1_thread_cpu"] = (peer_total / one_cpu).into();
        report["speedup_1_thread_wall"] = (peer_total / one.total).into();
        report["speedup_2_threads_wall"] = (peer_total / two.total).into();
        report["speedup_by_phase_1_thread_cpu"] = serde_json::json!({
            "marching_cubes": f("marching_cubes") / one.cpu[0],
            "smoothing": f("smoothing") / one.cpu[1],
            "components": f("components") / one.cpu[2],
        });
        report["volumes_with_different_v_f_or_components"] = differ.into();
        report["peer_versions"] = p["versions"].clone();
    }
    println!("{report}");
}
