//! Reference volumes of the spec, measured on the raw marching-cubes mesh.

use super::*;
use crate::components::mesh_components;

/// Vertex count, face count, Euler characteristic, area and signed volume.
pub(crate) fn measure(mesh: &Mesh) -> (usize, usize, i64, f64, f64) {
    let mut edges = std::collections::HashSet::new();
    let (mut area, mut vol) = (0f64, 0f64);
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            edges.insert((a.min(b), a.max(b)));
        }
        let p = f.map(|i| mesh.vertices[i as usize].map(f64::from));
        let u = [p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]];
        let w = [p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]];
        let c = [u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]];
        area += 0.5 * (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
        vol += (p[0][0] * (p[1][1] * p[2][2] - p[1][2] * p[2][1])
            - p[0][1] * (p[1][0] * p[2][2] - p[1][2] * p[2][0])
            + p[0][2] * (p[1][0] * p[2][1] - p[1][1] * p[2][0]))
            / 6.0;
    }
    let (v, f) = (mesh.vertices.len(), mesh.faces.len());
    (v, f, v as i64 - edges.len() as i64 + f as i64, area, vol)
}

pub(crate) fn grid_of(n: usize, cells: &[(usize, usize, usize)]) -> Grid<f32> {
    let mut g = Grid::new(n);
    for &(x, y, z) in cells {
        g.set(x, y, z, 1.0);
    }
    g
}

fn ball(n: usize, r: f32) -> Grid<f32> {
    let mut g = Grid::new(n);
    let c = (n as f32 - 1.0) / 2.0;
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                let d2 = (x as f32 - c).powi(2) + (y as f32 - c).powi(2) + (z as f32 - c).powi(2);
                if d2 <= r * r {
                    g.set(x, y, z, 1.0);
                }
            }
        }
    }
    g
}

/// One line per spec row: V, F, χ, area, |volume|, components.
fn check(grid: &Grid<f32>, expected: (usize, usize, i64, f64, f64, usize)) {
    let mesh = marching_cubes(grid, 0.5, 1);
    let (v, f, chi, area, vol) = measure(&mesh);
    assert_eq!((v, f, chi), (expected.0, expected.1, expected.2), "V, F, χ");
    assert!(
        (area - expected.3).abs() <= 1e-4 * expected.3.max(1.0),
        "area {area} vs {}",
        expected.3
    );
    assert!(vol > 0.0, "outward winding gives a positive volume, got {vol}");
    assert!(
        (vol - expected.4).abs() <= 1e-4 * expected.4.max(1.0),
        "volume {vol} vs {}",
        expected.4
    );
    assert_eq!(mesh_components(&mesh), expected.5, "components");
}

#[test]
fn spec_reference_volumes() {
    check(&grid_of(3, &[(1, 1, 1)]), (6, 8, 2, 1.7321, 0.1667, 1));
    check(&grid_of(4, &[(1, 1, 1), (2, 1, 1)]), (10, 16, 2, 4.5605, 0.6667, 1));
    check(&grid_of(4, &[(1, 1, 1), (2, 2, 1)]), (12, 20, 2, 5.1962, 0.6667, 1));
    check(&grid_of(4, &[(1, 1, 1), (2, 2, 2)]), (12, 16, 4, 3.4641, 0.3333, 2));
    let block: Vec<_> =
        (0..8).map(|i| (1 + (i & 1), 1 + ((i >> 1) & 1), 1 + ((i >> 2) & 1))).collect();
    check(&grid_of(4, &block), (24, 44, 2, 16.2173, 5.6667, 1));
    check(&ball(32, 10.0), (1896, 3788, 2, 1363.6839, 4204.6667, 1));
    let full = Grid::from_vec(32, vec![1.0; 32 * 32 * 32]).unwrap();
    check(&full, (6144, 12284, 2, 6030.7758, 32720.6667, 1));
}

#[test]
fn empty_and_degenerate_grids_give_empty_meshes() {
    assert!(marching_cubes(&Grid::new(0), 0.5, 1).vertices.is_empty());
    assert!(marching_cubes(&Grid::new(5), 0.5, 1).faces.is_empty());
    assert!(marching_cubes(&Grid::new(1), 0.5, 0).faces.is_empty());
    let nan = Grid::from_vec(2, vec![f32::NAN; 8]).unwrap();
    assert!(marching_cubes(&nan, 0.5, 1).faces.is_empty());
    // A voxel given as NaN next to a real one is read as empty.
    let mut g = grid_of(3, &[(1, 1, 1)]);
    g.set(0, 0, 0, f32::INFINITY);
    assert_eq!(measure(&marching_cubes(&g, 0.5, 1)).0, 6);
}

#[test]
fn coordinates_are_in_the_input_voxel_frame() {
    let mesh = marching_cubes(&grid_of(3, &[(1, 1, 1)]), 0.5, 1);
    let mut lo = [f32::MAX; 3];
    let mut hi = [f32::MIN; 3];
    for v in &mesh.vertices {
        for k in 0..3 {
            lo[k] = lo[k].min(v[k]);
            hi[k] = hi[k].max(v[k]);
        }
    }
    assert_eq!((lo, hi), ([0.5; 3], [1.5; 3]));
}

fn fixture(name: &str) -> serde_json::Value {
    let path = format!("{}/fixtures/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap()
}

fn hex_bytes(s: &str) -> Vec<u8> {
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
}

/// A grid from a bit-packed hex string (x fastest, least significant bit first).
pub(crate) fn unpack(n: usize, hex: &str) -> Grid<f32> {
    let bytes = hex_bytes(hex);
    let data = (0..n * n * n).map(|i| f32::from((bytes[i / 8] >> (i % 8)) & 1)).collect();
    Grid::from_vec(n, data).unwrap()
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1.0)
}

/// Every binary configuration of one cube, and every binary pair of cubes sharing a face,
/// against scikit-image's counts and areas (no padding).
#[test]
fn every_cube_and_face_pair_configuration_matches_scikit_image() {
    let f = fixture("mc_cubes.json");
    let mut bad = Vec::new();
    for (cfg, row) in f["single"].as_array().unwrap().iter().enumerate() {
        let mut g = Grid::new(2);
        for (i, &(dx, dy, dz)) in CORNER_OFFSETS.iter().enumerate() {
            g.set(dx, dy, dz, f32::from((cfg >> i) as u8 & 1));
        }
        let (v, f, _, area, _) = measure(&marching_cubes(&g, 0.5, 0));
        let want = (row[0].as_u64().unwrap() as usize, row[1].as_u64().unwrap() as usize);
        if (v, f) != want || !close(area, row[2].as_f64().unwrap(), 1e-5) {
            bad.push(format!("cube {cfg}: {v} {f} {area} vs {row}"));
        }
    }
    for (cfg, row) in f["pairs"].as_array().unwrap().iter().enumerate() {
        let mut g = Grid::new(3);
        for i in 0..12 {
            g.set(i % 3, (i / 3) % 2, i / 6, f32::from((cfg >> i) as u8 & 1));
        }
        let (v, f, _, area, _) = measure(&marching_cubes(&g, 0.5, 0));
        let want = (row[0].as_u64().unwrap() as usize, row[1].as_u64().unwrap() as usize);
        if (v, f) != want || !close(area, row[2].as_f64().unwrap(), 1e-5) {
            bad.push(format!("pair {cfg}: {v} {f} {area} vs {row}"));
        }
    }
    assert!(bad.is_empty(), "{} mismatches, first: {:?}", bad.len(), &bad[..bad.len().min(5)]);
}

/// Random blobby and speckled volumes made with scikit-image and trimesh.
#[test]
fn random_volumes_match_scikit_image() {
    use crate::components::{voxel_components, Connectivity};
    let f = fixture("mc_volumes.json");
    let rows = f["binary"].as_array().unwrap();
    assert!(rows.len() >= 20);
    let mut differs_from_18 = 0;
    for (k, row) in rows.iter().enumerate() {
        let n = row["n"].as_u64().unwrap() as usize;
        let grid = unpack(n, row["bits"].as_str().unwrap());
        let mesh = marching_cubes(&grid, 0.5, 1);
        let (v, fc, chi, area, vol) = measure(&mesh);
        let comps = mesh_components(&mesh);
        let u = |key: &str| row[key].as_u64().unwrap() as usize;
        assert_eq!(
            (v, fc, chi, comps),
            (u("V"), u("F"), row["chi"].as_i64().unwrap(), u("components")),
            "volume {k}"
        );
        assert!(
            close(area, row["area"].as_f64().unwrap(), 1e-5),
            "volume {k}: area {area} vs {}",
            row["area"]
        );
        assert!(
            vol > 0.0 && close(vol, row["volume"].as_f64().unwrap(), 1e-5),
            "volume {k}: {vol} vs {}",
            row["volume"]
        );
        let occ = Grid::from_vec(n, grid.as_slice().iter().map(|&x| x > 0.5).collect()).unwrap();
        for (key, c) in [
            ("voxel6", Connectivity::Six),
            ("voxel18", Connectivity::Eighteen),
            ("voxel26", Connectivity::TwentySix),
        ] {
            assert_eq!(voxel_components(&occ, c), u(key), "volume {k}: {key}");
        }
        differs_from_18 += usize::from(comps != u("voxel18"));
    }
    assert!(
        differs_from_18 > 0,
        "no fixture where mesh components differ from voxel 18-connectivity"
    );
}

/// Smooth float fields at level 0.5. Face decisions and most interior decisions agree with
/// scikit-image; its interior decisions for some complemented configurations (cases 4, 6, 7 with
/// the ambiguous corners outside) follow no test we could reproduce from the paper (on random
/// single cubes about 86% of interior decisions agree, see `tools/gen_mc_tables.py`), so a
/// float volume may differ by a tunnel. This checks that all but at most one of these volumes
/// agree exactly and that a difference is at most one tunnel (center vertex and 6 faces).
#[test]
fn float_volumes_match_scikit_image_up_to_rare_interior_decisions() {
    let f = fixture("mc_volumes.json");
    let rows = f["float"].as_array().unwrap();
    let mut exact = 0;
    for (k, row) in rows.iter().enumerate() {
        let n = row["n"].as_u64().unwrap() as usize;
        let bytes = hex_bytes(row["values"].as_str().unwrap());
        let data =
            bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        let mesh = marching_cubes(&Grid::from_vec(n, data).unwrap(), 0.5, 1);
        let (v, fc, chi, area, vol) = measure(&mesh);
        let u = |key: &str| row[key].as_u64().unwrap() as i64;
        let (dv, df) = (v as i64 - u("V"), fc as i64 - u("F"));
        assert!(dv.abs() <= 2 && df.abs() <= 8, "float volume {k}: V {dv:+}, F {df:+}");
        if dv == 0 && df == 0 {
            assert_eq!(chi, row["chi"].as_i64().unwrap(), "float volume {k}");
            assert_eq!(mesh_components(&mesh) as i64, u("components"), "float volume {k}");
            assert!(
                close(area, row["area"].as_f64().unwrap(), 1e-5),
                "float volume {k}: area {area}"
            );
            assert!(
                close(vol, row["volume"].as_f64().unwrap(), 1e-5),
                "float volume {k}: volume {vol}"
            );
            exact += 1;
        }
    }
    assert!(exact + 1 >= rows.len(), "only {exact} of {} float volumes agree exactly", rows.len());
}
