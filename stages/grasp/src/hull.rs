//! An incremental (beneath–beyond, Quickhull point order) convex hull in `D` dimensions, sized
//! for the Ferrari–Canny metric: a few dozen wrench points in ℝ⁶, where the only question asked
//! is how deep the origin lies inside the hull.
//!
//! The hull is kept as simplicial facets, each with a unit outward normal `a` and offset `b`
//! (`a·x + b ≤ 0` inside) and its `D` neighbors (neighbor `k` lies across the ridge that omits
//! vertex `k`). Points are inserted farthest-first; a point within the distance tolerance of
//! every facet is treated as inside, so coplanar input (the eight cone edges of one contact lie
//! in a 2-plane of ℝ⁶) never creates degenerate facets. Input spanning fewer than `D` dimensions
//! is reported as [`HullError::LowRank`]. When rounding breaks the facet topology (never seen on
//! the wrench sets of this crate), the input is joggled by a deterministic 1e-13-relative
//! perturbation and the hull is rebuilt, as Qhull's `QJ` does.

/// The relative tolerance (times the largest absolute coordinate) below which a point counts as
/// lying on a facet and a depth counts as zero.
pub const DISTANCE_TOLERANCE: f64 = 1e-12;

/// The relative tolerance below which the points are taken to span fewer than `D` dimensions.
pub const RANK_TOLERANCE: f64 = 1e-9;

/// Why no hull was built.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum HullError {
    #[error("points span {rank} of {dim} dimensions")]
    LowRank { rank: usize, dim: usize },
    #[error("non-finite point coordinates")]
    NonFinite,
    #[error("more than 65535 points")]
    TooManyPoints,
    #[error("hull topology broken by rounding")]
    Topology,
}

/// One facet of a hull: its vertices (indices into the input) and its hyperplane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Facet<const D: usize> {
    pub vertices: [u16; D],
    /// Unit outward normal.
    pub normal: [f64; D],
    /// Offset: the hyperplane is `normal·x + offset = 0`, the interior `normal·x + offset < 0`.
    pub offset: f64,
}

/// A full-dimensional convex hull.
#[derive(Clone, Debug)]
pub struct Hull<const D: usize> {
    facets: Vec<Facet<D>>,
    tolerance: f64,
}

impl<const D: usize> Hull<D> {
    /// The hull of `points`; coplanar points are allowed, rank-deficient input is an error.
    pub fn new(points: &[[f64; D]]) -> Result<Self, HullError> {
        match Builder::build(points) {
            Err(HullError::Topology) => {}
            other => return other,
        }
        let scale = max_abs(points);
        let mut joggled = points.to_vec();
        for attempt in 0..3 {
            let size = scale * 1e-13 * 10f64.powi(attempt);
            let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ attempt as u64;
            for p in &mut joggled {
                for x in p.iter_mut() {
                    state = splitmix(state);
                    let u = (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
                    *x += size * u;
                }
            }
            match Builder::build(&joggled) {
                Err(HullError::Topology) => joggled.copy_from_slice(points),
                other => return other,
            }
        }
        Err(HullError::Topology)
    }

    pub fn facets(&self) -> &[Facet<D>] {
        &self.facets
    }

    /// The absolute distance tolerance used while building (relative tolerance times the
    /// largest absolute input coordinate).
    pub fn tolerance(&self) -> f64 {
        self.tolerance
    }

    /// The distance from the origin to the hull's boundary when the origin lies strictly
    /// inside (deeper than the tolerance), else 0.
    pub fn origin_depth(&self) -> f64 {
        let depth = self.facets.iter().map(|f| -f.offset).fold(f64::INFINITY, f64::min);
        if depth > self.tolerance {
            depth
        } else {
            0.0
        }
    }
}

/// The depth of the origin inside the hull of `points` (see [`Hull::origin_depth`]); 0 when the
/// points span fewer than `D` dimensions or cannot be hulled.
pub fn origin_depth<const D: usize>(points: &[[f64; D]]) -> f64 {
    Hull::new(points).map(|h| h.origin_depth()).unwrap_or(0.0)
}

fn max_abs<const D: usize>(points: &[[f64; D]]) -> f64 {
    points.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()))
}

fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[inline]
fn dot<const D: usize>(a: &[f64; D], b: &[f64; D]) -> f64 {
    let mut s = 0.0;
    for k in 0..D {
        s += a[k] * b[k];
    }
    s
}

const NONE: u32 = u32::MAX;

#[derive(Clone, Copy)]
struct Node<const D: usize> {
    facet: Facet<D>,
    neighbors: [u32; D],
    alive: bool,
}

impl<const D: usize> Node<D> {
    #[inline]
    fn distance(&self, p: &[f64; D]) -> f64 {
        dot(&self.facet.normal, p) + self.facet.offset
    }
}

struct Builder<'a, const D: usize> {
    points: &'a [[f64; D]],
    nodes: Vec<Node<D>>,
    interior: [f64; D],
    tolerance: f64,
    pivot_floor: f64,
    /// The facet each pending point lies above, or `NONE` once it is a vertex or inside.
    assigned: Vec<u32>,
    above: Vec<f64>,
    /// Per node: the insertion step that last tested it and whether it was visible then.
    stamp: Vec<u32>,
    visible_flag: Vec<bool>,
}

impl<'a, const D: usize> Builder<'a, D> {
    fn build(points: &'a [[f64; D]]) -> Result<Hull<D>, HullError> {
        assert!((2..=9).contains(&D), "hull dimension {D} unsupported: this is a bug in pipeline");
        if points.iter().flatten().any(|x| !x.is_finite()) {
            return Err(HullError::NonFinite);
        }
        if points.len() > u16::MAX as usize {
            return Err(HullError::TooManyPoints);
        }
        let scale = max_abs(points);
        let mut b = Builder {
            points,
            nodes: Vec::with_capacity(64),
            interior: [0.0; D],
            tolerance: DISTANCE_TOLERANCE * scale,
            pivot_floor: 1e-14 * scale,
            assigned: vec![NONE; points.len()],
            above: vec![0.0; points.len()],
            stamp: Vec::new(),
            visible_flag: Vec::new(),
        };
        let simplex = b.initial_simplex(scale)?;
        b.seed(&simplex)?;
        let mut step = 0u32;
        while let Some(p) = b.farthest_pending() {
            step += 1;
            b.insert(p, step)?;
        }
        let facets = b.nodes.iter().filter(|n| n.alive).map(|n| n.facet).collect();
        Ok(Hull { facets, tolerance: b.tolerance })
    }

    /// `D + 1` affinely independent points, greedily spread out: each next one is the point
    /// farthest from the affine hull of those chosen.
    fn initial_simplex(&self, scale: f64) -> Result<Vec<usize>, HullError> {
        let pts = self.points;
        let low = |rank| HullError::LowRank { rank, dim: D };
        if pts.is_empty() || scale == 0.0 {
            return Err(low(0));
        }
        let norm2 = |p: &[f64; D]| dot(p, p);
        let first =
            (0..pts.len()).max_by(|&i, &j| norm2(&pts[i]).total_cmp(&norm2(&pts[j]))).unwrap_or(0);
        let mut chosen = vec![first];
        let mut basis: Vec<[f64; D]> = Vec::with_capacity(D);
        let threshold = RANK_TOLERANCE * scale;
        for rank in 0..D {
            let mut best = (0.0, usize::MAX, [0.0; D]);
            for (i, p) in pts.iter().enumerate() {
                let mut r = [0.0; D];
                for k in 0..D {
                    r[k] = p[k] - pts[first][k];
                }
                for _ in 0..2 {
                    for q in &basis {
                        let c = dot(&r, q);
                        for k in 0..D {
                            r[k] -= c * q[k];
                        }
                    }
                }
                let d = norm2(&r).sqrt();
                if d > best.0 {
                    best = (d, i, r);
                }
            }
            if best.0 <= threshold {
                return Err(low(rank));
            }
            let mut q = best.2;
            for x in q.iter_mut() {
                *x /= best.0;
            }
            basis.push(q);
            chosen.push(best.1);
        }
        Ok(chosen)
    }

    fn seed(&mut self, simplex: &[usize]) -> Result<(), HullError> {
        for &i in simplex {
            for k in 0..D {
                self.interior[k] += self.points[i][k] / (D + 1) as f64;
            }
        }
        for omit in 0..=D {
            let mut vertices = [0u16; D];
            let mut neighbors = [0u32; D];
            let mut slot = 0;
            for (m, &i) in simplex.iter().enumerate() {
                if m != omit {
                    vertices[slot] = i as u16;
                    neighbors[slot] = m as u32;
                    slot += 1;
                }
            }
            let facet = self.hyperplane(vertices, 0).ok_or(HullError::Topology)?;
            self.nodes.push(Node { facet, neighbors, alive: true });
        }
        for &i in simplex {
            self.assigned[i] = NONE;
        }
        let all: Vec<u32> = (0..self.nodes.len() as u32).collect();
        for p in 0..self.points.len() {
            if !simplex.contains(&p) {
                self.assign(p, &all);
            }
        }
        Ok(())
    }

    /// Assign point `p` to the candidate facet it lies farthest above, or to none.
    fn assign(&mut self, p: usize, candidates: &[u32]) {
        let mut best = (self.tolerance, NONE);
        for &f in candidates {
            let d = self.nodes[f as usize].distance(&self.points[p]);
            if d > best.0 {
                best = (d, f);
            }
        }
        self.assigned[p] = best.1;
        self.above[p] = best.0;
    }

    fn farthest_pending(&self) -> Option<usize> {
        let mut best: Option<usize> = None;
        for p in 0..self.points.len() {
            if self.assigned[p] != NONE && best.is_none_or(|b| self.above[p] > self.above[b]) {
                best = Some(p);
            }
        }
        best
    }

    /// The facet through `vertices`, oriented away from the interior point. `base` is the slot
    /// whose vertex serves as the origin of the difference vectors.
    fn hyperplane(&self, vertices: [u16; D], base: usize) -> Option<Facet<D>> {
        let origin = self.points[vertices[base] as usize];
        let mut rows = [[0.0; D]; D];
        let mut r = 0;
        for (slot, &v) in vertices.iter().enumerate() {
            if slot != base {
                for k in 0..D {
                    rows[r][k] = self.points[v as usize][k] - origin[k];
                }
                r += 1;
            }
        }
        let mut normal = null_vector(&mut rows, self.pivot_floor)?;
        let mut offset = -dot(&normal, &origin);
        if dot(&normal, &self.interior) + offset > 0.0 {
            for x in normal.iter_mut() {
                *x = -*x;
            }
            offset = -offset;
        }
        Some(Facet { vertices, normal, offset })
    }

    fn tested(&self, f: u32, step: u32) -> bool {
        self.stamp.get(f as usize) == Some(&step)
    }

    fn mark(&mut self, f: u32, step: u32, visible: bool) {
        let n = self.nodes.len();
        if self.stamp.len() < n {
            self.stamp.resize(n, 0);
            self.visible_flag.resize(n, false);
        }
        self.stamp[f as usize] = step;
        self.visible_flag[f as usize] = visible;
    }

    fn insert(&mut self, p: usize, step: u32) -> Result<(), HullError> {
        let start = self.assigned[p];
        self.assigned[p] = NONE;
        let point = self.points[p];
        // The visible facets (connected to the one `p` was assigned to) and the horizon ridges.
        let mut visible = vec![start];
        self.mark(start, step, true);
        let mut horizon: Vec<(u32, usize)> = Vec::new();
        let mut i = 0;
        while i < visible.len() {
            let v = visible[i];
            i += 1;
            for slot in 0..D {
                let n = self.nodes[v as usize].neighbors[slot];
                if !self.tested(n, step) {
                    let is_visible = self.nodes[n as usize].distance(&point) > self.tolerance;
                    self.mark(n, step, is_visible);
                    if is_visible {
                        visible.push(n);
                    }
                }
                if !self.visible_flag[n as usize] {
                    horizon.push((v, slot));
                }
            }
        }
        // One new facet per horizon ridge: the visible facet's vertices with `p` in the slot
        // across from the hidden neighbor.
        let first_new = self.nodes.len() as u32;
        for &(v, slot) in &horizon {
            let old = self.nodes[v as usize];
            let hidden = old.neighbors[slot];
            let mut vertices = old.facet.vertices;
            vertices[slot] = p as u16;
            let facet = self.hyperplane(vertices, slot).ok_or(HullError::Topology)?;
            let mut neighbors = [NONE; D];
            neighbors[slot] = hidden;
            let id = self.nodes.len() as u32;
            self.nodes.push(Node { facet, neighbors, alive: true });
            let back = self.nodes[hidden as usize]
                .neighbors
                .iter()
                .position(|&x| x == v)
                .ok_or(HullError::Topology)?;
            self.nodes[hidden as usize].neighbors[back] = id;
        }
        // Link the new facets to each other: they meet along ridges through `p`, named by the
        // remaining D − 2 vertices.
        let mut ridges: Vec<(u128, u32, usize)> = Vec::with_capacity(horizon.len() * (D - 1));
        for (h, &(_, apex)) in horizon.iter().enumerate() {
            let id = first_new + h as u32;
            let vertices = self.nodes[id as usize].facet.vertices;
            for omit in 0..D {
                if omit == apex {
                    continue;
                }
                let mut key = [0u16; 8];
                let mut len = 0;
                for (k, &x) in vertices.iter().enumerate() {
                    if k != omit && k != apex {
                        key[len] = x;
                        len += 1;
                    }
                }
                key[..len].sort_unstable();
                let packed = key[..len].iter().fold(0u128, |acc, &x| (acc << 16) | x as u128);
                ridges.push((packed, id, omit));
            }
        }
        ridges.sort_unstable();
        if !ridges.len().is_multiple_of(2) {
            return Err(HullError::Topology);
        }
        for pair in ridges.chunks_exact(2) {
            let ((ka, fa, sa), (kb, fb, sb)) = (pair[0], pair[1]);
            if ka != kb || fa == fb {
                return Err(HullError::Topology);
            }
            self.nodes[fa as usize].neighbors[sa] = fb;
            self.nodes[fb as usize].neighbors[sb] = fa;
        }
        for w in ridges.windows(3) {
            if w[0].0 == w[2].0 {
                return Err(HullError::Topology);
            }
        }
        for &v in &visible {
            self.nodes[v as usize].alive = false;
        }
        // Points above a removed facet move to a new facet or are inside now.
        let new: Vec<u32> = (first_new..self.nodes.len() as u32).collect();
        for q in 0..self.points.len() {
            let f = self.assigned[q];
            if f != NONE && !self.nodes[f as usize].alive {
                self.assign(q, &new);
            }
        }
        Ok(())
    }
}

/// The unit vector orthogonal to the first `D − 1` rows, by Gaussian elimination with complete
/// pivoting; `None` when the rows are (nearly) dependent.
fn null_vector<const D: usize>(rows: &mut [[f64; D]; D], floor: f64) -> Option<[f64; D]> {
    let mut perm: [usize; D] = std::array::from_fn(|k| k);
    for k in 0..D - 1 {
        let (mut pr, mut pc, mut best) = (k, k, 0.0);
        for (r, row) in rows.iter().enumerate().take(D - 1).skip(k) {
            for c in k..D {
                let x = row[perm[c]].abs();
                if x > best {
                    (pr, pc, best) = (r, c, x);
                }
            }
        }
        if best <= floor {
            return None;
        }
        rows.swap(k, pr);
        perm.swap(k, pc);
        let pivot = rows[k][perm[k]];
        for r in k + 1..D - 1 {
            let factor = rows[r][perm[k]] / pivot;
            if factor != 0.0 {
                for c in k..D {
                    rows[r][perm[c]] -= factor * rows[k][perm[c]];
                }
            }
        }
    }
    let mut x = [0.0; D];
    x[perm[D - 1]] = 1.0;
    for k in (0..D - 1).rev() {
        let mut s = 0.0;
        for c in k + 1..D {
            s += rows[k][perm[c]] * x[perm[c]];
        }
        x[perm[k]] = -s / rows[k][perm[k]];
    }
    let norm = dot(&x, &x).sqrt();
    if !norm.is_finite() || norm == 0.0 {
        return None;
    }
    for v in x.iter_mut() {
        *v /= norm;
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube3(half: f64, center: [f64; 3]) -> Vec<[f64; 3]> {
        let mut pts = Vec::new();
        for i in 0..8 {
            let s = |b: usize| if i & (1 << b) != 0 { half } else { -half };
            pts.push([center[0] + s(0), center[1] + s(1), center[2] + s(2)]);
        }
        pts
    }

    #[test]
    fn cube_depth_is_distance_to_nearest_face() {
        let hull = Hull::new(&cube3(1.0, [0.2, -0.1, 0.3])).unwrap();
        assert!((hull.origin_depth() - 0.7).abs() < 1e-12);
        // 6 square faces, two triangles each.
        assert_eq!(hull.facets().len(), 12);
    }

    #[test]
    fn origin_outside_or_on_boundary_gives_zero() {
        assert_eq!(origin_depth(&cube3(1.0, [1.5, 0.0, 0.0])), 0.0);
        assert_eq!(origin_depth(&cube3(1.0, [1.0, 0.0, 0.0])), 0.0);
    }

    #[test]
    fn interior_and_coplanar_points_do_not_change_the_hull() {
        let mut pts = cube3(1.0, [0.0; 3]);
        pts.extend([[0.0, 0.0, 1.0], [0.5, -0.5, 1.0], [0.1, 0.2, 0.3], [1.0, 1.0, 0.0]]);
        let hull = Hull::new(&pts).unwrap();
        assert!((hull.origin_depth() - 1.0).abs() < 1e-12);
        for f in hull.facets() {
            for p in &pts {
                assert!(dot(&f.normal, p) + f.offset <= 1e-12);
            }
        }
    }

    #[test]
    fn low_rank_is_reported() {
        let flat = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]];
        assert_eq!(Hull::new(&flat).unwrap_err(), HullError::LowRank { rank: 2, dim: 3 });
        assert_eq!(origin_depth::<3>(&[]), 0.0);
        assert_eq!(origin_depth(&[[0.0; 3]; 4]), 0.0);
        assert_eq!(Hull::new(&[[f64::NAN, 0.0, 0.0]]).unwrap_err(), HullError::NonFinite);
    }

    #[test]
    fn six_dim_cross_polytope_matches_analytic_depth() {
        // The cross-polytope ±e_k: facets at distance 1/√6 from the center.
        let mut pts = Vec::new();
        for k in 0..6 {
            let mut p = [0.0; 6];
            p[k] = 1.0;
            pts.push(p);
            p[k] = -1.0;
            pts.push(p);
        }
        let hull = Hull::new(&pts).unwrap();
        assert_eq!(hull.facets().len(), 64);
        assert!((hull.origin_depth() - 1.0 / 6f64.sqrt()).abs() < 1e-14);
    }

    #[test]
    fn six_cube_has_twelve_faces_worth_of_facets_at_unit_depth() {
        let mut pts = Vec::new();
        for i in 0..64 {
            pts.push(std::array::from_fn(|b| if i & (1 << b) != 0 { 1.0 } else { -1.0 }));
        }
        let hull = Hull::<6>::new(&pts).unwrap();
        assert!((hull.origin_depth() - 1.0).abs() < 1e-14);
        let mut normals: Vec<[i8; 6]> = hull
            .facets()
            .iter()
            .map(|f| std::array::from_fn(|k| f.normal[k].round() as i8))
            .collect();
        normals.sort_unstable();
        normals.dedup();
        assert_eq!(normals.len(), 12);
    }
}
