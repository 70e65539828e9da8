//! The magnitudes of acceptance 3: mean robust quality with the defaults on voxel spheres,
//! cubes and boxes (32³ through `remesh`), analytic meshes, and KIT objects (as loaded, and
//! voxelized then remeshed). Prints one JSON line per object and a summary per group.
//!
//! `cargo run --release -p grasp --example report_grasp [kit-folder]`

use geometry::remesh::{remesh, RemeshParams};
use geometry::voxelize::{voxelize, VoxelizeConfig};
use geometry::{Grid, Mesh};
use grasp::shapes::{box_mesh, icosphere};
use grasp::{evaluate_object, GraspParams};
use rayon::prelude::*;

fn voxel_shape(inside: impl Fn(f32, f32, f32) -> bool) -> Mesh {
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
    remesh(&Grid::from_vec(n, data).unwrap(), &RemeshParams::default())
}

fn occupancy_to_mesh(g: &Grid<bool>) -> Mesh {
    let d: Vec<f32> = g.as_slice().iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
    remesh(&Grid::from_vec(g.resolution(), d).unwrap(), &RemeshParams::default())
}

fn main() {
    let kit = std::env::args().nth(1).unwrap_or_else(|| "/work/shared/data/kit".into());
    let mut objects: Vec<(String, String, Mesh)> = Vec::new();
    for r in [9.0f32, 10.5, 12.0, 13.5] {
        objects.push((
            "voxel sphere".into(),
            format!("r {r}"),
            voxel_shape(move |x, y, z| (x * x + y * y + z * z).sqrt() <= r),
        ));
    }
    for h in [8.0f32, 10.0, 12.0] {
        objects.push((
            "voxel cube".into(),
            format!("side {}", 2.0 * h),
            voxel_shape(move |x, y, z| x.abs().max(y.abs()).max(z.abs()) <= h),
        ));
    }
    for (a, b, c) in [(8.0f32, 10.0f32, 14.0f32), (6.0, 12.0, 12.0), (8.0, 8.0, 13.0)] {
        objects.push((
            "voxel box".into(),
            format!("{}x{}x{}", 2.0 * a, 2.0 * b, 2.0 * c),
            voxel_shape(move |x, y, z| x.abs() <= a && y.abs() <= b && z.abs() <= c),
        ));
    }
    for s in [2u32, 3, 4] {
        objects.push((
            "icosphere".into(),
            format!("subdivisions {s}"),
            icosphere(10.0, [16.0; 3], s),
        ));
    }
    for n in [4u32, 10] {
        objects.push((
            "analytic cube".into(),
            format!("{n}x{n} per face"),
            box_mesh([20.0; 3], [16.0; 3], n),
        ));
    }
    objects.push((
        "analytic box".into(),
        "20x28x36".into(),
        box_mesh([20.0, 28.0, 36.0], [16.0; 3], 10),
    ));
    let names =
        ["CoffeeBox", "BakingSoda", "BlueSaltCube", "ChocMarshmallows", "CatSitting", "Clown"];
    for name in names {
        let path = std::path::Path::new(&kit).join(format!("{name}_800_tex.obj"));
        match geometry::load::load_mesh(&path) {
            Ok(mesh) => {
                let grid = voxelize(&mesh, &VoxelizeConfig::default());
                objects.push(("kit voxelized".into(), name.into(), occupancy_to_mesh(&grid)));
                objects.push(("kit as loaded".into(), name.into(), mesh));
            }
            Err(e) => eprintln!("{}: {e}", path.display()),
        }
    }
    let params = GraspParams::default();
    let results: Vec<_> = objects
        .par_iter()
        .enumerate()
        .map(|(i, (_, _, m))| evaluate_object(m, &params, 7, i as u32))
        .collect();
    let mut groups: Vec<(String, Vec<f64>, u32, u32)> = Vec::new();
    for ((group, name, mesh), q) in objects.iter().zip(&results) {
        let zeros: u32 = q.grasp_rows.iter().map(|g| g.zero_samples).sum();
        let total = q.grasp_rows.len() as u32 * params.samples;
        println!(
            "{}",
            serde_json::json!({
                "group": group, "object": name, "faces": mesh.faces.len(),
                "score": q.score, "nominal_mean": q.nominal_mean, "grasps": q.grasps,
                "zero_fraction": zeros as f64 / total.max(1) as f64, "reason": q.reason,
            })
        );
        if q.reason.is_none() {
            match groups.iter_mut().find(|g| &g.0 == group) {
                Some(g) => {
                    g.1.push(q.score);
                    g.2 += zeros;
                    g.3 += total;
                }
                None => groups.push((group.clone(), vec![q.score], zeros, total)),
            }
        }
    }
    for (group, scores, zeros, total) in groups {
        let n = scores.len() as f64;
        let mean = scores.iter().sum::<f64>() / n;
        let std =
            (scores.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
        println!(
            "{}",
            serde_json::json!({
                "summary": group, "objects": scores.len(), "mean": mean, "std": std,
                "zero_fraction": zeros as f64 / total.max(1) as f64,
            })
        );
    }
}
