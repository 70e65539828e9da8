//! The runtime half of the case analysis: which tiling a cube gets, given its configuration and
//! its corner values (`value - level`). Ambiguous faces are decided by the sign of the bilinear
//! saddle (`A·C − B·D` compared for the inside and outside diagonals; a tie within `f32::EPSILON`
//! joins the inside corners, which is what makes binary grids at 0.5 follow 18-connectivity),
//! and an interior ambiguity by the interior test of Lewiner et al.: the bilinear section through
//! the cube at a chosen height, and whether its inside corners connect.

use super::tables::{
    AMBIGUOUS, AMBIGUOUS_LEN, EDGES, FACES, INTERIOR_TEST, SLOT_BASE, TILING, TILING_OFFSET,
};

/// The tiling of a cube: triangles as cube-edge triples (12 is the cube-center vertex).
pub fn tiling(cfg: usize, v: &[f32; 8]) -> &'static [u8] {
    let mut fb = 0usize;
    for j in 0..AMBIGUOUS_LEN[cfg] as usize {
        let [a, b, c, d] = FACES[AMBIGUOUS[cfg][j] as usize];
        if inside_joined(v[a as usize], v[b as usize], v[c as usize], v[d as usize]) {
            fb |= 1 << j;
        }
    }
    let slot = SLOT_BASE[cfg] as usize + fb;
    let test = INTERIOR_TEST[slot];
    let tunnel = test != 255 && (interior_connected(test & 0x7f, v) ^ (test & 0x80 != 0));
    let k = 2 * slot + usize::from(tunnel);
    &TILING[TILING_OFFSET[k] as usize..TILING_OFFSET[k + 1] as usize]
}

/// On an ambiguous face A, B, C, D (cyclic, A and C of one sign), are the inside corners joined?
fn inside_joined(a: f32, b: f32, c: f32, d: f32) -> bool {
    let dd = a * c - b * d;
    dd.abs() < f32::EPSILON || a * dd > 0.0
}

/// Whether the inside corners of the section A, B, C, D (cyclic) are connected.
// The one-sided comparisons with `f32::EPSILON` are the decision rule (a tie goes one way for
// code 5 and the other way for code 10), not float equality.
#[allow(clippy::float_equality_without_abs)]
fn section_connected(at: f32, bt: f32, ct: f32, dt: f32) -> bool {
    let code = u8::from(at >= 0.0)
        | u8::from(bt >= 0.0) << 1
        | u8::from(ct >= 0.0) << 2
        | u8::from(dt >= 0.0) << 3;
    match code {
        7 | 11 | 13 | 14 | 15 => true,
        5 => at * ct - bt * dt >= f32::EPSILON,
        10 => at * ct - bt * dt < f32::EPSILON,
        _ => false,
    }
}

/// The four edges parallel to each axis, cyclic around a section, as (start, end) corners.
const AXIS_EDGES: [[[usize; 2]; 4]; 3] = [
    [[0, 1], [3, 2], [7, 6], [4, 5]],
    [[0, 3], [1, 2], [5, 6], [4, 7]],
    [[0, 4], [1, 5], [2, 6], [3, 7]],
];

/// Interior test `code`: 0..=2 the section of maximal saddle across that axis; `3 + e` the
/// section through the crossing on edge `e`, perpendicular to it.
fn interior_connected(code: u8, v: &[f32; 8]) -> bool {
    if code < 3 {
        let [[a0, a1], [b0, b1], [c0, c1], [d0, d1]] = AXIS_EDGES[code as usize];
        let a = (v[a1] - v[a0]) * (v[c1] - v[c0]) - (v[b1] - v[b0]) * (v[d1] - v[d0]);
        let b = v[c0] * (v[a1] - v[a0]) + v[a0] * (v[c1] - v[c0])
            - v[d0] * (v[b1] - v[b0])
            - v[b0] * (v[d1] - v[d0]);
        if a == 0.0 {
            return false;
        }
        let t = -b / (2.0 * a);
        if !(0.0..=1.0).contains(&t) {
            return false;
        }
        section_connected(
            v[a0] + (v[a1] - v[a0]) * t,
            v[b0] + (v[b1] - v[b0]) * t,
            v[c0] + (v[c1] - v[c0]) * t,
            v[d0] + (v[d1] - v[d0]) * t,
        )
    } else {
        let e = (code - 3) as usize;
        let [p, q] = EDGES[e].map(usize::from);
        let axis = axis_of(p, q);
        let square = AXIS_EDGES[axis];
        let i = square.iter().position(|s| (s[0] == p && s[1] == q) || (s[0] == q && s[1] == p));
        let Some(i) = i else { return false };
        // Orient every parallel edge like e: starting on e's start side.
        let start_side = corner_xyz(p)[axis];
        let orient =
            |s: [usize; 2]| if corner_xyz(s[0])[axis] == start_side { s } else { [s[1], s[0]] };
        let [p, q] = orient(square[i]);
        let t = v[p] / (v[p] - v[q]);
        let at = |k: usize| {
            let [x, y] = orient(square[(i + k) % 4]);
            v[x] + (v[y] - v[x]) * t
        };
        section_connected(0.0, at(1), at(2), at(3))
    }
}

/// The axis along which corners `p` and `q` of an edge differ.
fn axis_of(p: usize, q: usize) -> usize {
    let (a, b) = (corner_xyz(p), corner_xyz(q));
    (0..3).find(|&k| a[k] != b[k]).unwrap_or(0)
}

fn corner_xyz(c: usize) -> [usize; 3] {
    const XYZ: [[usize; 3]; 8] =
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]];
    XYZ[c]
}
