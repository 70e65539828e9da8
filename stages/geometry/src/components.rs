//! Connected components: of a mesh by shared vertices (trimesh's `body_count` on the vertices
//! that faces reference), split into solid pieces and voids by the sign of each component's
//! enclosed volume, and of an occupancy grid with 6-, 18- or 26-connectivity (cheap extra
//! columns for the `components` stage).

use crate::{Grid, Mesh};

/// Which voxel neighbors count as connected.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Connectivity {
    /// Voxels sharing a face.
    Six,
    /// Voxels sharing a face or an edge.
    Eighteen,
    /// Voxels sharing a face, an edge or a corner.
    TwentySix,
}

/// The number of connected pieces of `mesh`, where two vertices are linked when a face holds
/// both. Vertices no face references are not counted; faces with an out-of-range index are
/// ignored.
pub fn mesh_components(mesh: &Mesh) -> usize {
    let n = mesh.vertices.len();
    let mut uf = UnionFind::new(n);
    let mut used = vec![false; n];
    for f in &mesh.faces {
        if f.iter().any(|&i| i as usize >= n) {
            continue;
        }
        for &i in f {
            used[i as usize] = true;
        }
        uf.union(f[0] as usize, f[1] as usize);
        uf.union(f[1] as usize, f[2] as usize);
    }
    (0..n).filter(|&i| used[i] && uf.find(i) == i).count()
}

/// The mesh's components split by the sign of the volume each encloses: `(solids, voids)`.
///
/// A closed surface wound outward (counter-clockwise seen from outside, as marching cubes
/// winds the boundary of the occupied region) encloses a positive volume by the divergence
/// theorem, V = Σ_faces v₀ · (v₁ × v₂) / 6; the inner surface of an enclosed void bounds the
/// same region from the solid side, so it is wound inward and its volume is negative. Each
/// closed surface separates one solid piece from one empty region, so `solids + voids` is
/// [`mesh_components`]. A component enclosing no volume (a degenerate or open sheet) counts as
/// solid. Volumes are summed in f64 about the mesh's bounding-box center.
pub fn solids_and_voids(mesh: &Mesh) -> (usize, usize) {
    let n = mesh.vertices.len();
    let valid = |f: &[u32; 3]| f.iter().all(|&i| (i as usize) < n);
    let mut uf = UnionFind::new(n);
    for f in mesh.faces.iter().filter(|f| valid(f)) {
        uf.union(f[0] as usize, f[1] as usize);
        uf.union(f[1] as usize, f[2] as usize);
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for v in &mesh.vertices {
        for k in 0..3 {
            lo[k] = lo[k].min(v[k] as f64);
            hi[k] = hi[k].max(v[k] as f64);
        }
    }
    let center: [f64; 3] =
        std::array::from_fn(|k| if lo[k] <= hi[k] { (lo[k] + hi[k]) / 2.0 } else { 0.0 });
    let at = |i: u32| -> [f64; 3] {
        let v = mesh.vertices[i as usize];
        std::array::from_fn(|k| v[k] as f64 - center[k])
    };
    // The volume enclosed by each component, indexed by its root; `None` for vertices that
    // are no face's root.
    let mut volume: Vec<Option<f64>> = vec![None; n];
    for f in mesh.faces.iter().filter(|f| valid(f)) {
        let (a, b, c) = (at(f[0]), at(f[1]), at(f[2]));
        let cross =
            [b[1] * c[2] - b[2] * c[1], b[2] * c[0] - b[0] * c[2], b[0] * c[1] - b[1] * c[0]];
        let v = (a[0] * cross[0] + a[1] * cross[1] + a[2] * cross[2]) / 6.0;
        *volume[uf.find(f[0] as usize)].get_or_insert(0.0) += v;
    }
    let (mut solids, mut voids) = (0, 0);
    for v in volume.into_iter().flatten() {
        if v < 0.0 {
            voids += 1;
        } else {
            solids += 1;
        }
    }
    (solids, voids)
}

/// The number of connected components of the occupied voxels of `grid`.
pub fn voxel_components(grid: &Grid<bool>, connectivity: Connectivity) -> usize {
    let n = grid.resolution();
    let occ = grid.as_slice();
    let offsets: Vec<(i64, i64, i64)> = neighbor_offsets(connectivity);
    let mut uf = UnionFind::new(occ.len());
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                let i = grid.index(x, y, z);
                if !occ[i] {
                    continue;
                }
                for &(dx, dy, dz) in &offsets {
                    let (qx, qy, qz) = (x as i64 + dx, y as i64 + dy, z as i64 + dz);
                    if qx < 0 || qy < 0 || qz < 0 || qx >= n as i64 || qy >= n as i64 {
                        continue;
                    }
                    if qz >= n as i64 {
                        continue;
                    }
                    let j = grid.index(qx as usize, qy as usize, qz as usize);
                    if occ[j] {
                        uf.union(i, j);
                    }
                }
            }
        }
    }
    (0..occ.len()).filter(|&i| occ[i] && uf.find(i) == i).count()
}

/// Half of the neighborhood (the offsets that come earlier in memory order), enough for a
/// union-find sweep.
fn neighbor_offsets(connectivity: Connectivity) -> Vec<(i64, i64, i64)> {
    let mut out = Vec::new();
    for dz in -1i64..=1 {
        for dy in -1i64..=1 {
            for dx in -1i64..=1 {
                let nonzero = (dx != 0) as u32 + (dy != 0) as u32 + (dz != 0) as u32;
                let keep = match connectivity {
                    Connectivity::Six => nonzero == 1,
                    Connectivity::Eighteen => (1..=2).contains(&nonzero),
                    Connectivity::TwentySix => nonzero >= 1,
                };
                let earlier = (dz, dy, dx) < (0, 0, 0);
                if keep && earlier {
                    out.push((dx, dy, dz));
                }
            }
        }
    }
    out
}

/// Union-find with path halving and union by size.
struct UnionFind {
    parent: Vec<u32>,
    size: Vec<u32>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        Self { parent: (0..n as u32).collect(), size: vec![1; n] }
    }

    fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] as usize != x {
            let p = self.parent[x] as usize;
            self.parent[x] = self.parent[p];
            x = self.parent[x] as usize;
        }
        x
    }

    fn union(&mut self, a: usize, b: usize) {
        let (mut a, mut b) = (self.find(a), self.find(b));
        if a == b {
            return;
        }
        if self.size[a] < self.size[b] {
            std::mem::swap(&mut a, &mut b);
        }
        self.parent[b] = a as u32;
        self.size[a] += self.size[b];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_with(n: usize, cells: &[(usize, usize, usize)]) -> Grid<bool> {
        let mut g = Grid::new(n);
        for &(x, y, z) in cells {
            g.set(x, y, z, true);
        }
        g
    }

    #[test]
    fn voxel_connectivities_differ_as_expected() {
        let face = grid_with(4, &[(1, 1, 1), (2, 1, 1)]);
        let edge = grid_with(4, &[(1, 1, 1), (2, 2, 1)]);
        let corner = grid_with(4, &[(1, 1, 1), (2, 2, 2)]);
        use Connectivity::*;
        for (g, six, eighteen, twentysix) in
            [(&face, 1, 1, 1), (&edge, 2, 1, 1), (&corner, 2, 2, 1)]
        {
            assert_eq!(voxel_components(g, Six), six);
            assert_eq!(voxel_components(g, Eighteen), eighteen);
            assert_eq!(voxel_components(g, TwentySix), twentysix);
        }
        assert_eq!(voxel_components(&Grid::new(4), TwentySix), 0);
        assert_eq!(voxel_components(&Grid::new(0), Six), 0);
    }

    #[test]
    fn voxel_components_match_a_flood_fill() {
        // A deterministic speckle, checked against a naive BFS.
        let n = 9;
        let mut g = Grid::new(n);
        let mut s = 12345u64;
        for i in 0..n * n * n {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            g.as_mut_slice()[i] = (s >> 33).is_multiple_of(3);
        }
        for c in [Connectivity::Six, Connectivity::Eighteen, Connectivity::TwentySix] {
            assert_eq!(voxel_components(&g, c), bfs_components(&g, c));
        }
    }

    fn bfs_components(g: &Grid<bool>, c: Connectivity) -> usize {
        let n = g.resolution() as i64;
        let mut seen = vec![false; g.as_slice().len()];
        let mut count = 0;
        for start in 0..seen.len() {
            if !g.as_slice()[start] || seen[start] {
                continue;
            }
            count += 1;
            seen[start] = true;
            let mut stack = vec![start];
            while let Some(i) = stack.pop() {
                let (x, y, z) = ((i as i64) % n, (i as i64 / n) % n, i as i64 / (n * n));
                for dz in -1..=1i64 {
                    for dy in -1..=1i64 {
                        for dx in -1..=1i64 {
                            let k = dx.abs() + dy.abs() + dz.abs();
                            let ok = match c {
                                Connectivity::Six => k == 1,
                                Connectivity::Eighteen => k == 1 || k == 2,
                                Connectivity::TwentySix => k >= 1,
                            };
                            let (qx, qy, qz) = (x + dx, y + dy, z + dz);
                            if !ok || qx < 0 || qy < 0 || qz < 0 || qx >= n || qy >= n || qz >= n {
                                continue;
                            }
                            let j = (qx + n * (qy + n * qz)) as usize;
                            if g.as_slice()[j] && !seen[j] {
                                seen[j] = true;
                                stack.push(j);
                            }
                        }
                    }
                }
            }
        }
        count
    }

    /// An axis-aligned box of voxels `lo..hi` (exclusive) set to `value` in `g`.
    fn fill(g: &mut Grid<f32>, lo: usize, hi: usize, value: f32) {
        for z in lo..hi {
            for y in lo..hi {
                for x in lo..hi {
                    g.set(x, y, z, value);
                }
            }
        }
    }

    #[test]
    fn solids_and_voids_follow_the_winding_of_marching_cubes() {
        use crate::marching_cubes::marching_cubes;
        let split = |g: &Grid<f32>| {
            let mesh = marching_cubes(g, 0.5, 1);
            let (s, v) = solids_and_voids(&mesh);
            assert_eq!(s + v, mesh_components(&mesh));
            (s, v)
        };
        // A solid cube; a hollow one (one void); a cube in a hollow cube (two solids, one void);
        // two hollow cubes side by side (two of each).
        let mut g = Grid::new(14);
        fill(&mut g, 2, 9, 1.0);
        assert_eq!(split(&g), (1, 0));
        fill(&mut g, 4, 7, 0.0);
        assert_eq!(split(&g), (1, 1));
        let mut nested = Grid::new(16);
        fill(&mut nested, 1, 15, 1.0);
        fill(&mut nested, 3, 13, 0.0);
        fill(&mut nested, 6, 10, 1.0);
        assert_eq!(split(&nested), (2, 1));
        let mut two = Grid::new(20);
        for o in [0, 9] {
            for z in 2..9 {
                for y in 2..9 {
                    for x in 2 + o..9 + o {
                        let inner = (4..7).contains(&z)
                            && (4..7).contains(&y)
                            && (4 + o..7 + o).contains(&x);
                        two.set(x, y, z, if inner { 0.0 } else { 1.0 });
                    }
                }
            }
        }
        assert_eq!(split(&two), (2, 2));
        assert_eq!(solids_and_voids(&Mesh::default()), (0, 0));
    }

    #[test]
    fn a_unit_cube_wound_outward_is_a_solid_and_inward_a_void() {
        let vertices: Vec<[f32; 3]> = (0..8)
            .map(|k| [(k & 1) as f32, ((k >> 1) & 1) as f32, ((k >> 2) & 1) as f32])
            .collect();
        // Outward quads on corners 0..8 (bit 0 = x, bit 1 = y, bit 2 = z), as triangles.
        let quads =
            [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let faces: Vec<[u32; 3]> =
            quads.iter().flat_map(|[a, b, c, d]| [[*a, *b, *c], [*a, *c, *d]]).collect();
        let outward = Mesh { vertices: vertices.clone(), faces: faces.clone() };
        assert_eq!(solids_and_voids(&outward), (1, 0));
        let inward = Mesh { vertices, faces: faces.iter().map(|f| [f[0], f[2], f[1]]).collect() };
        assert_eq!(solids_and_voids(&inward), (0, 1));
    }

    #[test]
    fn mesh_components_count_pieces_by_shared_vertices() {
        let tri = |o: u32| [o, o + 1, o + 2];
        let mesh = Mesh {
            vertices: vec![[0.0; 3]; 10],
            // Two triangles sharing vertex 2, one apart, vertex 9 unreferenced.
            faces: vec![tri(0), [2, 3, 4], tri(5)],
        };
        assert_eq!(mesh_components(&mesh), 2);
        assert_eq!(mesh_components(&Mesh::default()), 0);
        let bad = Mesh { vertices: vec![[0.0; 3]; 3], faces: vec![[0, 1, 7]] };
        assert_eq!(mesh_components(&bad), 0);
    }
}
