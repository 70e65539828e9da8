//! Marching cubes with the topology of Lewiner et al. 2003 (the MC33 case analysis), as
//! scikit-image's `measure.marching_cubes(..., method='lewiner')` produces it: same vertex and
//! face counts, same surface, but wound outward (positive signed volume).
//!
//! - [`tables`]: the generated case tables (see `tools/gen_mc_tables.py` for how they are made).
//! - [`cases`]: the runtime decisions: the face test on ambiguous faces and the interior test.
//! - this module: the mesher that walks the cubes, shares one vertex per crossed grid edge and
//!   emits the tiling of each cube.
//!
//! Conventions: the grid is padded with `pad` layers of zeros so that surfaces close; a corner
//! is inside when `value - level > 0` strictly; non-finite values count as 0 (empty). Vertex
//! coordinates are in the voxel frame of the input grid (voxel centers at integers; the
//! padding shifts nothing).

pub mod cases;
pub mod tables;

use crate::{Grid, Mesh};

/// The iso-surface of `grid` at `level`, after padding with `pad` layers of zeros.
/// An empty grid (or one with no crossing) gives an empty mesh.
pub fn marching_cubes(grid: &Grid<f32>, level: f32, pad: usize) -> Mesh {
    let n = grid.resolution();
    if n == 0 {
        return Mesh::default();
    }
    let m = n + 2 * pad;
    if m < 2 {
        return Mesh::default();
    }
    let vals = padded_values(grid, level, pad);
    let inside: Vec<u8> = vals.iter().map(|&v| u8::from(v > 0.0)).collect();
    let mut mesher = Mesher::new(m, pad as f32);
    let mut corner = [0f32; 8];
    for z in 0..m - 1 {
        mesher.next_layer(z);
        for y in 0..m - 1 {
            // The four grid rows the cubes of this row touch; a column code holds their
            // inside bits at one x (bit 0: (y, z), 1: (y+1, z), 2: (y, z+1), 3: (y+1, z+1)).
            let rows = [
                m * (y + m * z),
                m * (y + 1 + m * z),
                m * (y + m * (z + 1)),
                m * (y + 1 + m * (z + 1)),
            ];
            let column = |x: usize| {
                inside[rows[0] + x]
                    | inside[rows[1] + x] << 1
                    | inside[rows[2] + x] << 2
                    | inside[rows[3] + x] << 3
            };
            let mut left = column(0);
            for x in 0..m - 1 {
                let right = column(x + 1);
                let cfg = usize::from(LEFT_CORNERS[left as usize] | RIGHT_CORNERS[right as usize]);
                left = right;
                if cfg == 0 || cfg == 255 {
                    continue;
                }
                for (i, &(dx, dy, dz)) in CORNER_OFFSETS.iter().enumerate() {
                    corner[i] = vals[(x + dx) + m * ((y + dy) + m * (z + dz))];
                }
                mesher.cube([x, y, z], cfg, &corner);
            }
        }
    }
    mesher.mesh
}

/// The cube configuration bits of a column code on the cube's low-x side (corners 0, 3, 4, 7)
/// and on its high-x side (corners 1, 2, 5, 6).
const LEFT_CORNERS: [u8; 16] = column_bits([0, 3, 4, 7]);
const RIGHT_CORNERS: [u8; 16] = column_bits([1, 2, 5, 6]);

const fn column_bits(corners: [u8; 4]) -> [u8; 16] {
    let mut table = [0u8; 16];
    let mut code = 0;
    while code < 16 {
        let mut bit = 0;
        while bit < 4 {
            if code & (1 << bit) != 0 {
                table[code] |= 1 << corners[bit];
            }
            bit += 1;
        }
        code += 1;
    }
    table
}

/// Corner i of a cube sits at the cube origin plus `CORNER_OFFSETS[i]`.
const CORNER_OFFSETS: [(usize, usize, usize); 8] =
    [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)];

/// `value - level` on the padded grid (x fastest), non-finite values read as 0.
fn padded_values(grid: &Grid<f32>, level: f32, pad: usize) -> Vec<f32> {
    let n = grid.resolution();
    let m = n + 2 * pad;
    let outside = 0.0 - level;
    let mut vals = vec![outside; m * m * m];
    let src = grid.as_slice();
    for z in 0..n {
        for y in 0..n {
            let row = &src[n * (y + n * z)..n * (y + n * z) + n];
            let start = pad + m * ((y + pad) + m * (z + pad));
            for (dst, &v) in vals[start..start + n].iter_mut().zip(row) {
                let v = if v.is_finite() { v } else { 0.0 };
                *dst = v - level;
            }
        }
    }
    vals
}

/// Walks the cubes layer by layer (z outermost). Crossed grid edges get one vertex each, found
/// again through two small arrays: x- and y-edges of the two grid layers the current cube
/// layer touches (by layer parity), and the z-edges between them.
struct Mesher {
    m: usize,
    pad: f32,
    /// Vertex of each x/y-edge, `2·(x + m·y) + axis` within the layer of parity `z & 1`;
    /// `u32::MAX` when not made yet.
    planar: Vec<u32>,
    /// Vertex of each z-edge from layer z to z + 1 of the current cube layer, `x + m·y`.
    vertical: Vec<u32>,
    mesh: Mesh,
}

impl Mesher {
    fn new(m: usize, pad: f32) -> Self {
        Self {
            m,
            pad,
            planar: vec![u32::MAX; 2 * 2 * m * m],
            vertical: vec![u32::MAX; m * m],
            mesh: Mesh::default(),
        }
    }

    /// Start cube layer `z`: grid layer z + 1 is new (its parity slot held layer z − 1).
    fn next_layer(&mut self, z: usize) {
        let layer = 2 * self.m * self.m;
        let start = ((z + 1) & 1) * layer;
        self.planar[start..start + layer].fill(u32::MAX);
        if z == 0 {
            self.planar[..layer].fill(u32::MAX);
        }
        self.vertical.fill(u32::MAX);
    }

    fn cube(&mut self, origin: [usize; 3], cfg: usize, v: &[f32; 8]) {
        let tiling = cases::tiling(cfg, v);
        let mut local = [u32::MAX; 13];
        for tri in tiling.chunks_exact(3) {
            let mut face = [0u32; 3];
            for (slot, &e) in face.iter_mut().zip(tri) {
                let e = e as usize;
                if local[e] == u32::MAX {
                    local[e] = if e == 12 {
                        self.center_vertex(origin, v)
                    } else {
                        self.edge_vertex(origin, e, v)
                    };
                }
                *slot = local[e];
            }
            self.mesh.faces.push(face);
        }
    }

    fn edge_vertex(&mut self, origin: [usize; 3], e: usize, v: &[f32; 8]) -> u32 {
        let [a, b] = tables::EDGES[e];
        let (pa, pb) = (corner_position(origin, a as usize), corner_position(origin, b as usize));
        // The grid edge is named by its lower corner and its axis.
        let axis = (0..3).find(|&k| pa[k] != pb[k]).unwrap_or(0);
        let lo = if pa[axis] < pb[axis] { pa } else { pb };
        let m = self.m;
        let slot = if axis == 2 {
            &mut self.vertical[lo[0] + m * lo[1]]
        } else {
            &mut self.planar[(lo[2] & 1) * 2 * m * m + 2 * (lo[0] + m * lo[1]) + axis]
        };
        if *slot != u32::MAX {
            return *slot;
        }
        // Claim the slot now; `push` below gives the index it will hold.
        *slot = self.mesh.vertices.len() as u32;
        let (va, vb) = (v[a as usize], v[b as usize]);
        let t = va / (va - vb);
        let mut p = [0f32; 3];
        for k in 0..3 {
            let (xa, xb) = (pa[k] as f32, pb[k] as f32);
            p[k] = xa + t * (xb - xa) - self.pad;
        }
        self.push(p)
    }

    /// The extra vertex of some tilings: the corners averaged with weights `1 / |value|`.
    fn center_vertex(&mut self, origin: [usize; 3], v: &[f32; 8]) -> u32 {
        let mut sum = [0f64; 3];
        let mut wsum = 0f64;
        for (i, &val) in v.iter().enumerate() {
            let w = 1.0 / f64::from(val.abs()).max(1e-12);
            let p = corner_position(origin, i);
            for k in 0..3 {
                sum[k] += w * p[k] as f64;
            }
            wsum += w;
        }
        let p = [0, 1, 2].map(|k| (sum[k] / wsum) as f32 - self.pad);
        self.push(p)
    }

    fn push(&mut self, p: [f32; 3]) -> u32 {
        self.mesh.vertices.push(p);
        (self.mesh.vertices.len() - 1) as u32
    }
}

fn corner_position(origin: [usize; 3], corner: usize) -> [usize; 3] {
    let (dx, dy, dz) = CORNER_OFFSETS[corner];
    [origin[0] + dx, origin[1] + dy, origin[2] + dz]
}

#[cfg(test)]
mod tests;
