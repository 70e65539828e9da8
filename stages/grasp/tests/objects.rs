//! Whole-object quality: magnitudes on spheres and cubes, determinism, bad meshes.

use geometry::Mesh;
use grasp::shapes::{box_mesh, icosphere};
use grasp::{evaluate_object, GraspParams, ObjectQuality};
use rayon::prelude::*;

/// Objects in voxel-like units (a 32³ grid: 20–28 voxels across); the preparation rescales.
fn objects() -> Vec<Mesh> {
    vec![
        icosphere(10.0, [16.0, 16.0, 16.0], 3),
        icosphere(13.0, [15.5, 16.0, 16.5], 3),
        box_mesh([20.0, 20.0, 20.0], [16.0, 16.0, 16.0], 10),
        box_mesh([24.0, 24.0, 24.0], [15.0, 16.0, 17.0], 12),
    ]
}

#[test]
fn spheres_and_cubes_have_dexnet_magnitudes() {
    let params = GraspParams::default();
    let mut total_zero = 0u32;
    let mut total = 0u32;
    let mut scores = Vec::new();
    for (id, mesh) in objects().iter().enumerate() {
        let q = evaluate_object(mesh, &params, 7, id as u32);
        assert_eq!(q.reason, None, "object {id}");
        assert_eq!(q.grasps, 10, "object {id}");
        assert_eq!(q.score, q.robust_mean);
        assert!(q.nominal_mean > 3.0 * q.robust_mean, "object {id}: {q:?}");
        for g in &q.grasp_rows {
            total_zero += g.zero_samples;
            total += params.samples;
        }
        scores.push(q.score);
    }
    let mean = scores.iter().sum::<f64>() / scores.len() as f64;
    assert!((0.0005..=0.0015).contains(&mean), "mean robust quality {mean}, scores {scores:?}");
    let zero_fraction = total_zero as f64 / total as f64;
    assert!(zero_fraction > 0.5, "zero fraction {zero_fraction}");
}

fn run_all(threads: usize, meshes: &[Mesh], params: &GraspParams) -> Vec<ObjectQuality> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        meshes
            .par_iter()
            .enumerate()
            .map(|(id, m)| evaluate_object(m, params, 3, id as u32))
            .collect()
    })
}

#[test]
fn scores_are_identical_across_runs_and_thread_counts() {
    let params = GraspParams { samples: 5, ..Default::default() };
    let meshes = objects();
    let one = run_all(1, &meshes, &params);
    let two = run_all(2, &meshes, &params);
    let again = run_all(2, &meshes, &params);
    assert_eq!(one, two);
    assert_eq!(two, again);
    // A different seed or object id changes the draws.
    let other = evaluate_object(&meshes[0], &params, 4, 0);
    assert_ne!(other.grasp_rows, one[0].grasp_rows);
}

#[test]
fn bad_meshes_score_zero_with_a_reason() {
    let params = GraspParams { samples: 2, ..Default::default() };
    let sphere = icosphere(10.0, [0.0; 3], 2);
    let mut open = sphere.clone();
    open.faces.truncate(open.faces.len() - 3);
    let mut nan = sphere.clone();
    nan.vertices[5][1] = f32::NAN;
    let mut out_of_range = sphere.clone();
    out_of_range.faces[0][2] = 10_000;
    let flat = Mesh {
        vertices: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        faces: vec![[0, 1, 2], [0, 2, 1]],
    };
    let degenerate = Mesh {
        vertices: vec![[0.0; 3], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0]],
        faces: vec![[0, 1, 2], [0, 2, 1]],
    };
    let cases = [
        (Mesh::default(), "empty"),
        (open, "open"),
        (nan, "non-finite"),
        (out_of_range, "out of range"),
        (flat, "flat"),
        (degenerate, "degenerate"),
    ];
    for (mesh, needle) in cases {
        let q = evaluate_object(&mesh, &params, 1, 0);
        assert_eq!(q.score, 0.0);
        assert_eq!(q.grasps, 0);
        let reason = q.reason.unwrap_or_default();
        assert!(reason.contains(needle), "expected `{needle}` in `{reason}`");
    }
    // Too large for the gripper: scaled so that its smallest side exceeds the jaw opening.
    let big = GraspParams { object_min_side: 0.08, ..params.clone() };
    let q = evaluate_object(&sphere, &big, 1, 0);
    assert_eq!((q.score, q.grasps), (0.0, 0));
    assert_eq!(q.reason.as_deref(), Some("no antipodal grasp found"));
}

#[test]
fn inward_winding_and_stray_degenerate_triangles_are_tolerated() {
    let params = GraspParams { samples: 5, ..Default::default() };
    let sphere = icosphere(10.0, [0.0; 3], 3);
    let reference = evaluate_object(&sphere, &params, 9, 0);
    assert!(reference.score > 0.0);
    // Reversed winding gives the same object.
    let mut flipped = sphere.clone();
    for f in &mut flipped.faces {
        f.swap(1, 2);
    }
    let q = evaluate_object(&flipped, &params, 9, 0);
    assert_eq!(q.reason, None);
    assert!(q.score > 0.0);
    // A zero-area sliver glued in (repeated index) is ignored.
    let mut sliver = sphere.clone();
    sliver.faces.push([0, 0, 1]);
    let q = evaluate_object(&sliver, &params, 9, 0);
    assert_eq!(q, reference);
}

/// A 32³ occupancy grid of the voxels whose centers satisfy `inside` (coordinates relative to
/// the grid center), through the pipeline's `remesh` (marching cubes at 0.5, smoothing).
fn remeshed(inside: impl Fn(f32, f32, f32) -> bool) -> Mesh {
    use geometry::remesh::{remesh, RemeshParams};
    let n = 32;
    let mut data = vec![0.0f32; n * n * n];
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                let c = |i: usize| i as f32 - 15.5;
                if inside(c(x), c(y), c(z)) {
                    data[x + n * (y + n * z)] = 1.0;
                }
            }
        }
    }
    remesh(&geometry::Grid::from_vec(n, data).unwrap(), &RemeshParams::default())
}

#[test]
fn remeshed_voxel_spheres_and_cubes_have_dexnet_magnitudes() {
    let params = GraspParams::default();
    let meshes = [
        remeshed(|x, y, z| (x * x + y * y + z * z).sqrt() <= 10.0),
        remeshed(|x, y, z| (x * x + y * y + z * z).sqrt() <= 13.0),
        remeshed(|x, y, z| x.abs().max(y.abs()).max(z.abs()) <= 10.0),
        remeshed(|x, y, z| x.abs().max(y.abs()).max(z.abs()) <= 12.0),
    ];
    let (mut zeros, mut total, mut sum) = (0, 0, 0.0);
    for (id, mesh) in meshes.iter().enumerate() {
        let q = evaluate_object(mesh, &params, 7, id as u32);
        assert_eq!(q.reason, None, "object {id}");
        assert!(q.grasps >= 5, "object {id}: {} grasps", q.grasps);
        zeros += q.grasp_rows.iter().map(|g| g.zero_samples).sum::<u32>();
        total += q.grasps as u32 * params.samples;
        sum += q.score;
    }
    let mean = sum / meshes.len() as f64;
    assert!((0.0005..=0.0015).contains(&mean), "mean robust quality {mean}");
    assert!(zeros as f64 / total as f64 > 0.5, "zero fraction {}", zeros as f64 / total as f64);
}
