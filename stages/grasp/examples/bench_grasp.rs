//! Benchmark of the mean robust grasp quality with the defaults (10 grasps × 25 samples) on
//! 32³ CSG-prior objects through `remesh`, on 1 and 2 threads, and of the 6-D hull against
//! Qhull (`qhull-enhanced`) on the 20-point wrench sets of the sampled grasps. Prints JSON.
//!
//! `cargo run --release -p grasp --example bench_grasp [objects]`

use std::time::Instant;

use geometry::csg::{objects, CsgConfig};
use geometry::remesh::{remesh, RemeshParams};
use geometry::{Grid, Mesh};
use grasp::hull::Hull;
use grasp::metric::wrenches;
use grasp::{evaluate_object, GraspParams, Object, ObjectQuality};
use nalgebra::Vector3;
use rayon::prelude::*;

fn meshes(count: u32) -> Vec<Mesh> {
    let ids: Vec<u32> = (0..count).collect();
    objects(&CsgConfig::default(), 1, &ids)
        .iter()
        .map(|g| {
            let density: Vec<f32> =
                g.as_slice().iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
            let grid = Grid::from_vec(g.resolution(), density).expect("cubic grid");
            remesh(&grid, &RemeshParams::default())
        })
        .collect()
}

#[path = "../../../examples/common/cpu.rs"]
mod cpu;
use cpu::cpu_seconds;

/// Wall seconds, CPU seconds and the scores of every object on a pool of `threads`.
fn run(threads: usize, meshes: &[Mesh], params: &GraspParams) -> (f64, f64, Vec<ObjectQuality>) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    let (start, cpu) = (Instant::now(), cpu_seconds());
    let out = pool.install(|| {
        meshes
            .par_iter()
            .enumerate()
            .map(|(i, m)| evaluate_object(m, params, 7, i as u32))
            .collect()
    });
    (start.elapsed().as_secs_f64(), cpu_seconds() - cpu, out)
}

fn qhull_depth(points: &[[f64; 6]]) -> f64 {
    match qhull_enhanced::Qh::builder().compute(true).build_from_iter(points.iter().copied()) {
        Ok(qh) => qh.facets().map(|f| -f.offset()).fold(f64::INFINITY, f64::min).max(0.0),
        Err(_) => 0.0,
    }
}

fn main() {
    let count: u32 = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(32);
    let params = GraspParams::default();
    let t = Instant::now();
    let meshes = meshes(count);
    let prep = t.elapsed().as_secs_f64();
    let (t1, c1, q1) = run(1, &meshes, &params);
    let (t2, c2, q2) = run(2, &meshes, &params);
    assert_eq!(q1, q2, "scores depend on the thread count");
    let n = count as f64;
    let scored: Vec<f64> = q1.iter().filter(|q| q.reason.is_none()).map(|q| q.score).collect();

    // The hull alone, on the wrench sets of every sampled grasp (unit normal forces).
    let model = params.contact_model();
    let mut sets: Vec<Vec<[f64; 6]>> = Vec::new();
    for (q, mesh) in q1.iter().zip(&meshes) {
        let Ok(object) = Object::new(mesh, params.object_min_side) else { continue };
        for g in &q.grasp_rows {
            let c: Vec<Vector3<f64>> =
                g.contacts.iter().map(|c| object.to_object_frame(c)).collect();
            sets.push(
                wrenches(&c, &g.inward_normals, &[1.0, 1.0], &Vector3::zeros(), &model).unwrap(),
            );
        }
    }
    let repeat = 20;
    let t = Instant::now();
    let mut ours = Vec::new();
    for _ in 0..repeat {
        ours = sets.iter().map(|s| Hull::new(s).map(|h| h.origin_depth()).unwrap_or(0.0)).collect();
    }
    let ours_s = t.elapsed().as_secs_f64() / (repeat * sets.len()) as f64;
    let t = Instant::now();
    let theirs: Vec<f64> = sets.iter().map(|s| qhull_depth(s)).collect();
    let qhull_s = t.elapsed().as_secs_f64() / sets.len() as f64;
    let max_rel = ours
        .iter()
        .zip(&theirs)
        .filter(|(_, b)| **b > 1e-9)
        .map(|(a, b)| ((a - b) / b).abs())
        .fold(0.0, f64::max);
    let same_decisions = ours.iter().zip(&theirs).all(|(a, b)| (*a > 0.0) == (*b > 1e-9));
    println!(
        "{}",
        serde_json::json!({
            "bench": "grasp",
            "objects": count,
            "object_kind": "csg_prior 32³ → remesh (marching cubes 0.5, Laplacian smoothing)",
            "params": "defaults: 10 grasps × 25 samples",
            "prepare_seconds": prep,
            "threads_1": { "seconds": t1, "cpu_seconds": c1, "objects_per_second_per_core": n / t1, "objects_per_cpu_second": n / c1 },
            "threads_2": { "seconds": t2, "cpu_seconds": c2, "objects_per_second_per_core": n / t2 / 2.0, "objects_per_cpu_second": n / c2 },
            "identical_across_thread_counts": true,
            "scored_objects": scored.len(),
            "mean_score": scored.iter().sum::<f64>() / scored.len().max(1) as f64,
            "hull": {
                "sets": sets.len(),
                "points_per_set": sets.first().map(|s| s.len()),
                "ours_microseconds": ours_s * 1e6,
                "qhull_enhanced_microseconds": qhull_s * 1e6,
                "speedup": qhull_s / ours_s,
                "same_force_closure_decisions": same_decisions,
                "max_relative_difference": max_rel,
            },
            "load_average": std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim(),
        })
    );
}
