//! Laplacian smoothing as trimesh's `filter_laplacian` does it with its defaults: the umbrella
//! operator with equal weights over the vertices that follow each vertex in some face's
//! winding, an explicit update `V ← V + λ·(L·V − V)`, and a volume constraint that rescales the
//! mesh about the input's center of mass after every iteration.
//!
//! Positions are carried in `f64` during the iterations (as trimesh does) and written back as
//! `f32` at the end. Everything is sequential per mesh: meshes are parallelized one level up.

use crate::Mesh;

/// The parameters of [`laplacian_smooth`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LaplacianParams {
    /// Number of explicit passes (the paper uses 3).
    pub iterations: usize,
    /// Diffusion speed λ; stable for `0 < λ ≤ 1`.
    pub lamb: f32,
    /// Restore the input's signed volume after every pass by scaling about its center of mass.
    pub volume_constraint: bool,
}

impl Default for LaplacianParams {
    fn default() -> Self {
        Self { iterations: 3, lamb: 0.5, volume_constraint: true }
    }
}

/// Smooth `mesh` in place. Meshes without faces, and passes that would divide by a zero
/// volume, leave the positions unchanged.
pub fn laplacian_smooth(mesh: &mut Mesh, p: &LaplacianParams) {
    if mesh.faces.is_empty() || p.iterations == 0 || mesh.vertices.is_empty() {
        return;
    }
    let n = mesh.vertices.len();
    let (offsets, neighbors) = followers(mesh);
    let mut pos: Vec<[f64; 3]> =
        mesh.vertices.iter().map(|v| [f64::from(v[0]), f64::from(v[1]), f64::from(v[2])]).collect();
    let (vol0, center) = volume_and_center(&pos, &mesh.faces);
    let lamb = f64::from(p.lamb);
    let mut next = pos.clone();
    for _ in 0..p.iterations {
        for u in 0..n {
            let nb = &neighbors[offsets[u] as usize..offsets[u + 1] as usize];
            if nb.is_empty() {
                next[u] = pos[u];
                continue;
            }
            let mut s = [0.0f64; 3];
            for &w in nb {
                let q = pos[w as usize];
                s[0] += q[0];
                s[1] += q[1];
                s[2] += q[2];
            }
            let inv = 1.0 / nb.len() as f64;
            let x = pos[u];
            for k in 0..3 {
                next[u][k] = x[k] + lamb * (s[k] * inv - x[k]);
            }
        }
        std::mem::swap(&mut pos, &mut next);
        if p.volume_constraint {
            let vol = signed_volume(&pos, &mesh.faces);
            let ratio = vol0 / vol;
            if ratio.is_finite() && ratio > 0.0 {
                let scale = ratio.cbrt();
                for x in pos.iter_mut() {
                    for k in 0..3 {
                        x[k] = (x[k] - center[k]) * scale + center[k];
                    }
                }
            }
        }
    }
    for (v, x) in mesh.vertices.iter_mut().zip(&pos) {
        *v = [x[0] as f32, x[1] as f32, x[2] as f32];
    }
}

/// For every vertex u, the distinct vertices w such that some face runs u → w, as a CSR pair
/// (offsets of length `n + 1`, sorted neighbor lists). Built by counting into buckets, then
/// sorting and deduplicating each (short) bucket.
fn followers(mesh: &Mesh) -> (Vec<u32>, Vec<u32>) {
    let n = mesh.vertices.len();
    let valid = |f: &&[u32; 3]| f.iter().all(|&i| (i as usize) < n);
    let mut counts = vec![0u32; n + 1];
    for f in mesh.faces.iter().filter(valid) {
        for &u in f {
            counts[u as usize + 1] += 1;
        }
    }
    for i in 0..n {
        counts[i + 1] += counts[i];
    }
    let mut fill = counts.clone();
    let mut raw = vec![0u32; counts[n] as usize];
    for f in mesh.faces.iter().filter(valid) {
        for (u, w) in [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])] {
            raw[fill[u as usize] as usize] = w;
            fill[u as usize] += 1;
        }
    }
    let mut offsets = vec![0u32; n + 1];
    let mut neighbors = Vec::with_capacity(raw.len());
    for u in 0..n {
        let bucket = &mut raw[counts[u] as usize..counts[u + 1] as usize];
        bucket.sort_unstable();
        let before = neighbors.len();
        for (i, &w) in bucket.iter().enumerate() {
            if i == 0 || bucket[i - 1] != w {
                neighbors.push(w);
            }
        }
        offsets[u + 1] = offsets[u] + (neighbors.len() - before) as u32;
    }
    (offsets, neighbors)
}

fn det(a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> f64 {
    a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
        + a[2] * (b[0] * c[1] - b[1] * c[0])
}

fn face_corners(pos: &[[f64; 3]], f: &[u32; 3]) -> Option<[[f64; 3]; 3]> {
    Some([*pos.get(f[0] as usize)?, *pos.get(f[1] as usize)?, *pos.get(f[2] as usize)?])
}

/// The signed volume enclosed by the faces (positive for outward winding).
pub(crate) fn signed_volume(pos: &[[f64; 3]], faces: &[[u32; 3]]) -> f64 {
    faces.iter().filter_map(|f| face_corners(pos, f)).map(|[a, b, c]| det(a, b, c)).sum::<f64>()
        / 6.0
}

/// The signed volume and the center of mass of the enclosed solid (uniform density).
pub(crate) fn volume_and_center(pos: &[[f64; 3]], faces: &[[u32; 3]]) -> (f64, [f64; 3]) {
    let mut vol6 = 0.0;
    let mut m = [0.0f64; 3];
    for [a, b, c] in faces.iter().filter_map(|f| face_corners(pos, f)) {
        let d = det(a, b, c);
        vol6 += d;
        for k in 0..3 {
            m[k] += d * (a[k] + b[k] + c[k]);
        }
    }
    if vol6 == 0.0 {
        return (0.0, [0.0; 3]);
    }
    // Each tetrahedron (0, a, b, c) has centroid (a + b + c) / 4 and volume d / 6.
    let center = [m[0] / (4.0 * vol6), m[1] / (4.0 * vol6), m[2] / (4.0 * vol6)];
    (vol6 / 6.0, center)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::marching_cubes::marching_cubes;
    use crate::Grid;

    fn area(mesh: &Mesh) -> f64 {
        mesh.faces
            .iter()
            .map(|f| {
                let p = f.map(|i| mesh.vertices[i as usize].map(f64::from));
                let u = [p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]];
                let w = [p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]];
                let c = [
                    u[1] * w[2] - u[2] * w[1],
                    u[2] * w[0] - u[0] * w[2],
                    u[0] * w[1] - u[1] * w[0],
                ];
                0.5 * (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt()
            })
            .sum()
    }

    fn volume(mesh: &Mesh) -> f64 {
        let pos: Vec<[f64; 3]> = mesh.vertices.iter().map(|v| v.map(f64::from)).collect();
        signed_volume(&pos, &mesh.faces)
    }

    fn smoothed(cells: &[(usize, usize, usize)], n: usize) -> (Mesh, Mesh) {
        let mut g = Grid::new(n);
        for &(x, y, z) in cells {
            g.set(x, y, z, 1.0);
        }
        let raw = marching_cubes(&g, 0.5, 1);
        let mut s = raw.clone();
        laplacian_smooth(&mut s, &LaplacianParams::default());
        (raw, s)
    }

    #[test]
    fn spec_reference_areas_and_volumes() {
        let (raw, s) = smoothed(&[(1, 1, 1)], 3);
        assert!((area(&s) - 1.7321).abs() < 1e-4 && (volume(&s) - volume(&raw)).abs() < 1e-5);
        let (raw, s) = smoothed(&[(1, 1, 1), (2, 2, 1)], 4);
        assert!((area(&raw) - 5.1962).abs() < 1e-4);
        assert!((area(&s) - 6.4394).abs() < 1e-4, "edge pair {}", area(&s));
        assert!((volume(&s) - volume(&raw)).abs() < 1e-5);
        let c = 15.5f32;
        let cells: Vec<_> = (0..32 * 32 * 32)
            .map(|i| (i % 32, (i / 32) % 32, i / 1024))
            .filter(|&(x, y, z)| {
                (x as f32 - c).powi(2) + (y as f32 - c).powi(2) + (z as f32 - c).powi(2) <= 100.0
            })
            .collect();
        let (raw, s) = smoothed(&cells, 32);
        assert!((area(&s) - 1269.3447).abs() < 1e-3, "ball {}", area(&s));
        assert!(
            (volume(&s) - volume(&raw)).abs() < 1e-3 && (volume(&raw) - 4204.6667).abs() < 1e-3
        );
    }

    /// Vertex by vertex against trimesh's `filter_laplacian(lamb=0.5, iterations=3)` on the
    /// closed manifold fixtures. (On non-manifold meshes trimesh divides the sum over distinct
    /// followers by the count with repetitions, which pulls such vertices toward the origin;
    /// we average over distinct followers instead.)
    #[test]
    fn matches_trimesh_vertex_by_vertex() {
        let path = format!("{}/fixtures/smoothing.json", env!("CARGO_MANIFEST_DIR"));
        let cases: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let triple =
            |v: &serde_json::Value| -> [f64; 3] { [0, 1, 2].map(|k| v[k].as_f64().unwrap()) };
        let mut checked = 0;
        for case in cases.as_array().unwrap().iter().filter(|c| c["manifold"] == true) {
            let mut mesh = Mesh {
                vertices: case["vertices"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| triple(v).map(|x| x as f32))
                    .collect(),
                faces: case["faces"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|f| triple(f).map(|x| x as u32))
                    .collect(),
            };
            let want: Vec<[f64; 3]> =
                case["smoothed"].as_array().unwrap().iter().map(triple).collect();
            let before = volume(&mesh);
            laplacian_smooth(&mut mesh, &LaplacianParams::default());
            let name = case["name"].as_str().unwrap();
            for (i, (got, want)) in mesh.vertices.iter().zip(&want).enumerate() {
                for k in 0..3 {
                    let d = (f64::from(got[k]) - want[k]).abs();
                    assert!(
                        d <= 1e-4 * want[k].abs().max(1.0),
                        "{name}: vertex {i} {got:?} vs {want:?}"
                    );
                }
            }
            assert!(
                (volume(&mesh) - before).abs() <= 1e-4 * before.abs().max(1.0),
                "{name}: volume changed"
            );
            checked += 1;
        }
        assert!(checked >= 4);
    }

    #[test]
    fn degenerate_input_is_left_alone() {
        let mut empty = Mesh::default();
        laplacian_smooth(&mut empty, &LaplacianParams::default());
        assert_eq!(empty, Mesh::default());
        // A flat pair of triangles has zero volume: the constraint is skipped, smoothing still runs.
        let mut flat = Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
            faces: vec![[0, 1, 2], [0, 2, 3]],
        };
        laplacian_smooth(&mut flat, &LaplacianParams::default());
        assert!(flat.vertices.iter().flatten().all(|x| x.is_finite()));
    }

    #[test]
    fn followers_match_a_naive_set_construction() {
        // A pseudo-random face soup with repeated pairs, isolated vertices and a bad index.
        let n = 40u32;
        let mut state = 12345u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 33) % u64::from(n)) as u32
        };
        let mut faces: Vec<[u32; 3]> = (0..150).map(|_| [next(), next(), next()]).collect();
        faces.push([0, 1, n + 5]);
        let mesh = Mesh { vertices: vec![[0.0; 3]; n as usize], faces: faces.clone() };
        let (offsets, neighbors) = followers(&mesh);
        let mut want = vec![std::collections::BTreeSet::new(); n as usize];
        for f in faces.iter().filter(|f| f.iter().all(|&i| i < n)) {
            want[f[0] as usize].insert(f[1]);
            want[f[1] as usize].insert(f[2]);
            want[f[2] as usize].insert(f[0]);
        }
        for (u, set) in want.iter().enumerate() {
            let got = &neighbors[offsets[u] as usize..offsets[u + 1] as usize];
            assert_eq!(got, set.iter().copied().collect::<Vec<_>>().as_slice(), "vertex {u}");
        }
    }
}
