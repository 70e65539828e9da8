//! Connected components: of a mesh by shared vertices (trimesh's `body_count` on the vertices
//! that faces reference), and of an occupancy grid with 6-, 18- or 26-connectivity (cheap extra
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
