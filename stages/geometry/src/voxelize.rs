//! Meshes to occupancy grids: normalize into the grid, mark the voxels the surface crosses
//! (exact triangle/box overlap), then fill the interior.
//!
//! - Normalization: the mesh's bounding box is centered in the grid and scaled uniformly so
//!   that its longest side spans `n − 2·margin` voxels, shrunk by the relative [`SHRINK`] so
//!   that the extreme faces fall strictly inside the outermost voxel layer they touch instead of
//!   exactly on a voxel boundary. Voxel (i, j, k) is the cube of side 1 centered at (i, j, k).
//! - Surface: a voxel is occupied when some triangle meets its closed cube (the separating axis
//!   test of Akenine-Möller, "Fast 3D triangle-box overlap testing", 2001, in f64).
//! - Interior: every empty voxel that is not 6-connected to the border of the grid padded by one
//!   layer becomes occupied (what `scipy.ndimage.binary_fill_holes` and trimesh's `fill()` do);
//!   an open mesh such as a cup stays a shell.

use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::Rng;

use crate::{Grid, Mesh};

/// The relative shrink of the normalized mesh (see the module docs).
pub const SHRINK: f64 = 1e-5;

/// How meshes are placed into the grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VoxelizeConfig {
    /// Grid resolution `n`.
    pub resolution: usize,
    /// Empty voxels kept on each side of the longest bounding-box side.
    pub margin: usize,
}

impl Default for VoxelizeConfig {
    fn default() -> Self {
        Self { resolution: 32, margin: 1 }
    }
}

/// The mesh's vertices in voxel coordinates after normalization. A mesh without vertices gives
/// none; a mesh whose bounding box is a single point is centered without scaling.
pub fn normalize(mesh: &Mesh, config: &VoxelizeConfig) -> Vec<[f64; 3]> {
    let n = config.resolution as f64;
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for v in &mesh.vertices {
        for i in 0..3 {
            lo[i] = lo[i].min(v[i] as f64);
            hi[i] = hi[i].max(v[i] as f64);
        }
    }
    let longest = (0..3).map(|i| hi[i] - lo[i]).fold(0.0, f64::max);
    let span = (n - 2.0 * config.margin as f64) * (1.0 - SHRINK);
    let scale = if longest > 0.0 { span / longest } else { 1.0 };
    let middle = 0.5 * (n - 1.0);
    let center = [0, 1, 2].map(|i| 0.5 * (lo[i] + hi[i]));
    mesh.vertices
        .iter()
        .map(|v| [0, 1, 2].map(|i| (v[i] as f64 - center[i]) * scale + middle))
        .collect()
}

/// Normalize, mark surface voxels and fill the interior.
pub fn voxelize(mesh: &Mesh, config: &VoxelizeConfig) -> Grid<bool> {
    let points = normalize(mesh, config);
    fill_interior(&surface(&points, &mesh.faces, config.resolution))
}

/// The voxels of an `n`-grid whose closed cube some triangle meets; `points` are in voxel
/// coordinates. Faces with an index out of range or a non-finite corner are skipped (meshes
/// are checked when they are loaded).
pub fn surface(points: &[[f64; 3]], faces: &[[u32; 3]], n: usize) -> Grid<bool> {
    let mut grid = Grid::<bool>::new(n);
    for face in faces {
        let Some(tri) =
            face.iter().map(|&i| points.get(i as usize).copied()).collect::<Option<Vec<_>>>()
        else {
            continue;
        };
        let tri = [tri[0], tri[1], tri[2]];
        if tri.iter().flatten().any(|c| !c.is_finite()) {
            continue;
        }
        // The voxels whose closed cube meets the triangle's bounding box.
        let range = |axis: usize| {
            let lo = tri.iter().map(|p| p[axis]).fold(f64::INFINITY, f64::min);
            let hi = tri.iter().map(|p| p[axis]).fold(f64::NEG_INFINITY, f64::max);
            let first = (lo - 0.5).ceil().max(0.0);
            let last = (hi + 0.5).floor().min(n as f64 - 1.0);
            (first <= last).then_some(first as usize..=last as usize)
        };
        let (Some(xs), Some(ys), Some(zs)) = (range(0), range(1), range(2)) else {
            continue;
        };
        for z in zs {
            for y in ys.clone() {
                for x in xs.clone() {
                    let center = [x as f64, y as f64, z as f64];
                    if !*grid.get(x, y, z) && triangle_box_overlap(center, 0.5, &tri) {
                        grid.set(x, y, z, true);
                    }
                }
            }
        }
    }
    grid
}

/// Whether the triangle meets the closed axis-aligned cube of half side `half` at `center`
/// (Akenine-Möller's 13 separating axes: the box normals, the triangle normal and the nine
/// cross products of box normals with triangle edges).
pub fn triangle_box_overlap(center: [f64; 3], half: f64, tri: &[[f64; 3]; 3]) -> bool {
    let v = tri.map(|p| Vector3::new(p[0] - center[0], p[1] - center[1], p[2] - center[2]));
    let separated = |axis: Vector3<f64>| {
        let p = [axis.dot(&v[0]), axis.dot(&v[1]), axis.dot(&v[2])];
        let r = half * (axis.x.abs() + axis.y.abs() + axis.z.abs());
        let lo = p[0].min(p[1]).min(p[2]);
        let hi = p[0].max(p[1]).max(p[2]);
        lo > r || hi < -r
    };
    let edges = [v[1] - v[0], v[2] - v[1], v[0] - v[2]];
    let units = [Vector3::x(), Vector3::y(), Vector3::z()];
    if units.iter().any(|&u| separated(u)) {
        return false;
    }
    if separated(edges[0].cross(&edges[1])) {
        return false;
    }
    !units.iter().any(|u| edges.iter().any(|e| separated(u.cross(e))))
}

/// Occupy every empty voxel that is not 6-connected to the outside of the grid.
pub fn fill_interior(grid: &Grid<bool>) -> Grid<bool> {
    let n = grid.resolution();
    // Outside: empty voxels reachable from the border (equivalently, from a padding layer).
    let mut outside = vec![false; n * n * n];
    let mut stack = Vec::new();
    let idx = |x: usize, y: usize, z: usize| x + n * (y + n * z);
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                let border = x == 0 || y == 0 || z == 0 || x == n - 1 || y == n - 1 || z == n - 1;
                if border && !*grid.get(x, y, z) {
                    outside[idx(x, y, z)] = true;
                    stack.push((x, y, z));
                }
            }
        }
    }
    while let Some((x, y, z)) = stack.pop() {
        let mut visit = |x: usize, y: usize, z: usize| {
            let i = idx(x, y, z);
            if !outside[i] && !grid.as_slice()[i] {
                outside[i] = true;
                stack.push((x, y, z));
            }
        };
        if x > 0 {
            visit(x - 1, y, z);
        }
        if x + 1 < n {
            visit(x + 1, y, z);
        }
        if y > 0 {
            visit(x, y - 1, z);
        }
        if y + 1 < n {
            visit(x, y + 1, z);
        }
        if z > 0 {
            visit(x, y, z - 1);
        }
        if z + 1 < n {
            visit(x, y, z + 1);
        }
    }
    Grid::from_vec(n, outside.into_iter().map(|o| !o).collect()).expect("n³ values")
}

/// A rotation drawn uniformly from SO(3) (Shoemake's method).
pub fn random_rotation<R: Rng>(rng: &mut R) -> UnitQuaternion<f64> {
    let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
    let tau = std::f64::consts::TAU;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        b * (tau * u3).cos(),
        a * (tau * u2).sin(),
        a * (tau * u2).cos(),
        b * (tau * u3).sin(),
    ))
}

/// Rotation `r` of object `id` under `seed`: [`random_rotation`] on a ChaCha8 stream keyed by
/// blake3 over (seed, id, r), so it does not depend on the order or thread of the computation.
pub fn seeded_rotation(seed: u64, id: u32, r: u32) -> UnitQuaternion<f64> {
    use rand::SeedableRng;
    let mut hasher = blake3::Hasher::new();
    hasher.update(b"pipeline voxelize rotation v1");
    hasher.update(&seed.to_le_bytes());
    hasher.update(&id.to_le_bytes());
    hasher.update(&r.to_le_bytes());
    random_rotation(&mut rand_chacha::ChaCha8Rng::from_seed(*hasher.finalize().as_bytes()))
}

/// The mesh rotated about the origin.
pub fn rotate(mesh: &Mesh, rotation: &UnitQuaternion<f64>) -> Mesh {
    let vertices = mesh
        .vertices
        .iter()
        .map(|v| {
            let p = rotation * Point3::new(v[0] as f64, v[1] as f64, v[2] as f64);
            [p.x as f32, p.y as f32, p.z as f32]
        })
        .collect();
    Mesh { vertices, faces: mesh.faces.clone() }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(g: &Grid<bool>) -> usize {
        g.as_slice().iter().filter(|&&b| b).count()
    }

    /// An axis-aligned box mesh from `lo` to `hi`, outward winding.
    fn cuboid(lo: [f32; 3], hi: [f32; 3]) -> Mesh {
        let c = |i: usize| {
            [
                if i & 1 == 0 { lo[0] } else { hi[0] },
                if i & 2 == 0 { lo[1] } else { hi[1] },
                if i & 4 == 0 { lo[2] } else { hi[2] },
            ]
        };
        let quads =
            [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let faces = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
        Mesh { vertices: (0..8).map(c).collect(), faces }
    }

    /// A UV sphere of radius `r`.
    fn sphere(r: f32, rings: u32, segments: u32) -> Mesh {
        let mut vertices = vec![[0.0, 0.0, r]];
        for i in 1..rings {
            let t = std::f32::consts::PI * i as f32 / rings as f32;
            for j in 0..segments {
                let p = std::f32::consts::TAU * j as f32 / segments as f32;
                vertices.push([r * t.sin() * p.cos(), r * t.sin() * p.sin(), r * t.cos()]);
            }
        }
        vertices.push([0.0, 0.0, -r]);
        let last = vertices.len() as u32 - 1;
        let ring = |i: u32, j: u32| 1 + (i - 1) * segments + j % segments;
        let mut faces = Vec::new();
        for j in 0..segments {
            faces.push([0, ring(1, j), ring(1, j + 1)]);
            faces.push([last, ring(rings - 1, j + 1), ring(rings - 1, j)]);
            for i in 1..rings - 1 {
                faces.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
                faces.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
            }
        }
        Mesh { vertices, faces }
    }

    #[test]
    fn overlap_matches_a_sampled_oracle() {
        // A triangle meets the closed cube iff some point of it lies in the cube: sample
        // barycentric points densely and compare on triangles that either clearly meet or clearly
        // miss (a sampled distance above the sampling resolution).
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut checked = 0;
        for _ in 0..3000 {
            let tri: [[f64; 3]; 3] =
                std::array::from_fn(|_| std::array::from_fn(|_| rng.random_range(-1.5..1.5)));
            let steps = 60;
            let mut min_excess = f64::INFINITY;
            for a in 0..=steps {
                for b in 0..=steps - a {
                    let (u, w) = (a as f64 / steps as f64, b as f64 / steps as f64);
                    let p: [f64; 3] = std::array::from_fn(|i| {
                        tri[0][i] + u * (tri[1][i] - tri[0][i]) + w * (tri[2][i] - tri[0][i])
                    });
                    let excess = p.iter().map(|c| c.abs() - 0.5).fold(f64::NEG_INFINITY, f64::max);
                    min_excess = min_excess.min(excess);
                }
            }
            let overlap = triangle_box_overlap([0.0; 3], 0.5, &tri);
            if min_excess <= 0.0 {
                assert!(overlap, "sampled point inside but no overlap: {tri:?}");
                checked += 1;
            } else if min_excess > 0.1 {
                assert!(!overlap, "overlap reported but sampled distance {min_excess}: {tri:?}");
                checked += 1;
            }
        }
        assert!(checked > 2000, "only {checked} clear cases");
    }

    #[test]
    fn a_cube_fills_exactly_its_voxel_block() {
        // The longest side spans n − 2 = 14 voxels: voxels 1..=14 on x; y and z span 7 voxels.
        let mesh = cuboid([0.0, 0.0, 0.0], [2.0, 1.0, 1.0]);
        let g = voxelize(&mesh, &VoxelizeConfig { resolution: 16, margin: 1 });
        // y: 7 voxels centered at 7.5: 4.0..=11.0 spans [4.0, 11.0] → voxels 4..=11 (both ends touch).
        let points = normalize(&mesh, &VoxelizeConfig { resolution: 16, margin: 1 });
        let (ylo, yhi) = (
            points.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min),
            points.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max),
        );
        let expected_y: Vec<usize> =
            (0..16).filter(|&y| (y as f64 + 0.5) >= ylo && (y as f64 - 0.5) <= yhi).collect();
        for z in 0..16 {
            for y in 0..16 {
                for x in 0..16 {
                    let inside =
                        (1..=14).contains(&x) && expected_y.contains(&y) && expected_y.contains(&z);
                    assert_eq!(*g.get(x, y, z), inside, "voxel ({x}, {y}, {z})");
                }
            }
        }
    }

    #[test]
    fn sphere_fill_matches_the_ball_volume() {
        let g = voxelize(&sphere(1.0, 48, 96), &VoxelizeConfig { resolution: 32, margin: 1 });
        // Radius 15 voxels. Every voxel whose center is inside is filled, and a voxel whose cube
        // the surface crosses has its center within 15 + √3/2 of the center: the count lies
        // between about 4/3·π·14.9³ ≈ 13856 (the inscribed polygon) and 4/3·π·15.87³ ≈ 16741.
        let c = count(&g) as f64;
        assert!((13856.0..16741.0).contains(&c), "{c}");
        assert!(*g.get(15, 15, 15) && *g.get(16, 16, 16));
        assert!(!*g.get(0, 15, 15) && !*g.get(31, 16, 16));
    }

    #[test]
    fn open_meshes_stay_shells() {
        let mut cup = cuboid([0.0; 3], [1.0; 3]);
        cup.faces.truncate(10); // drop the x = 1 quad: an open box
        let config = VoxelizeConfig { resolution: 16, margin: 1 };
        let shell = voxelize(&cup, &config);
        let closed = voxelize(&cuboid([0.0; 3], [1.0; 3]), &config);
        assert!(!*shell.get(7, 7, 7), "the open box was filled");
        assert!(*closed.get(7, 7, 7));
        assert_eq!(count(&closed), 14 * 14 * 14);
        assert_eq!(count(&shell), 14 * 14 * 14 - 12 * 12 * 13);
    }

    #[test]
    fn fill_closes_cavities_but_not_tunnels() {
        let n = 7;
        let mut g = Grid::<bool>::new(n);
        for z in 1..6 {
            for y in 1..6 {
                for x in 1..6 {
                    let shell = [x, y, z].iter().any(|&c| c == 1 || c == 5);
                    g.set(x, y, z, shell);
                }
            }
        }
        assert_eq!(count(&fill_interior(&g)), 125);
        g.set(3, 3, 1, false); // a hole through the floor
        assert_eq!(count(&fill_interior(&g)), count(&g));
    }

    /// Components of occupied voxels under 6-connectivity.
    fn components6(g: &Grid<bool>) -> usize {
        let n = g.resolution();
        let mut seen = vec![false; n * n * n];
        let mut pieces = 0;
        for start in 0..n * n * n {
            if seen[start] || !g.as_slice()[start] {
                continue;
            }
            pieces += 1;
            seen[start] = true;
            let mut stack = vec![start];
            while let Some(i) = stack.pop() {
                let (x, y, z) = (i % n, (i / n) % n, i / (n * n));
                let mut next = Vec::new();
                if x > 0 {
                    next.push(i - 1)
                }
                if x + 1 < n {
                    next.push(i + 1)
                }
                if y > 0 {
                    next.push(i - n)
                }
                if y + 1 < n {
                    next.push(i + n)
                }
                if z > 0 {
                    next.push(i - n * n)
                }
                if z + 1 < n {
                    next.push(i + n * n)
                }
                for j in next {
                    if !seen[j] && g.as_slice()[j] {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        pieces
    }

    #[test]
    fn agrees_with_trimesh_on_the_fixture_meshes() {
        // fixtures/gen_voxelize_fixture.py: trimesh's voxelized(pitch=1).fill() on our
        // normalization. trimesh marks the voxels nearest to points sampled on the surface, so
        // each of its voxels has a surface point in its cube: its grid is a subset of ours.
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/voxelize");
        let doc: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("trimesh.json")).unwrap())
                .unwrap();
        for case in doc["cases"].as_array().unwrap() {
            let name = case["name"].as_str().unwrap();
            let n = case["resolution"].as_u64().unwrap() as usize;
            let mesh = crate::load::load_mesh(&dir.join(case["file"].as_str().unwrap())).unwrap();
            let ours = voxelize(
                &mesh,
                &VoxelizeConfig {
                    resolution: n,
                    margin: case["margin"].as_u64().unwrap() as usize,
                },
            );
            let hex = case["occupancy"].as_str().unwrap();
            let bytes: Vec<u8> = (0..hex.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
                .collect();
            let theirs: Vec<bool> =
                (0..n * n * n).map(|i| bytes[i / 8] >> (i % 8) & 1 == 1).collect();
            assert_eq!(
                theirs.iter().filter(|&&b| b).count() as u64,
                case["occupied"].as_u64().unwrap()
            );
            let (mut inter, mut union, mut missing) = (0, 0, 0);
            for (&a, &b) in ours.as_slice().iter().zip(&theirs) {
                inter += (a && b) as usize;
                union += (a || b) as usize;
                missing += (b && !a) as usize;
            }
            assert_eq!(missing, 0, "{name}: trimesh voxels that we leave empty");
            let iou = inter as f64 / union as f64;
            assert!(iou > 0.7, "{name}: IoU {iou}");
            assert_eq!(components6(&ours) as u64, case["components6"].as_u64().unwrap(), "{name}");
        }
    }

    #[test]
    fn rotations_are_uniform_enough_and_keep_lengths() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut mean = Vector3::zeros();
        for _ in 0..2000 {
            let q = random_rotation(&mut rng);
            let v = q * Vector3::z();
            assert!((v.norm() - 1.0).abs() < 1e-12);
            mean += v;
        }
        assert!((mean / 2000.0).norm() < 0.05);
        let m = rotate(&cuboid([0.0; 3], [1.0; 3]), &random_rotation(&mut rng));
        let d: f32 = (0..3).map(|i| (m.vertices[7][i] - m.vertices[0][i]).powi(2)).sum();
        assert!((d - 3.0).abs() < 1e-5);
    }
}
