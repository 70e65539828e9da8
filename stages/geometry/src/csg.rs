//! The paper's synthetic prior: objects made of a few cylinders merged by constructive solid
//! geometry, sampled on a voxel grid.
//!
//! Each object draws `cylinders` cylinders. A cylinder's radius and length are drawn uniformly
//! from [`CsgConfig::radius`] and [`CsgConfig::length`], fractions of the resolution `n`; its
//! axis is uniform on the sphere. The first cylinder's center is the grid center moved by up to
//! `0.1·n` along each axis; every later cylinder is centered at a uniform point on the axis of an
//! earlier one, so that the pieces touch ("merged"). A cylinder that would reach outside the box
//! `[1, n − 2]³` (one empty voxel layer on every side) is moved back inside, and scaled down when
//! it cannot fit at all. The first cylinder starts the solid; each later one is combined with an
//! operation drawn uniformly from `ops`; a draw that would leave the solid empty is redrawn (up
//! to [`MAX_REDRAWS`] times, then the cylinder is left out). A voxel is occupied when its center
//! lies inside the solid (parry3d point containment on the posed cylinders).
//!
//! Object `id` depends only on (seed, id, config): a ChaCha8 stream keyed by blake3 over them, so
//! the prior is identical for any thread count and any subset of ids.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d::query::PointQuery;
use parry3d::shape::Cylinder;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::Grid;

/// How many times a cylinder whose operation would empty the solid is redrawn.
pub const MAX_REDRAWS: usize = 32;

/// A CSG operation merging the next cylinder into the solid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CsgOp {
    Union,
    Difference,
    Intersection,
}

/// The prior's settings (the stage's parameters, minus the count).
#[derive(Clone, Debug, PartialEq)]
pub struct CsgConfig {
    /// Grid resolution `n`.
    pub resolution: usize,
    /// Cylinders per object.
    pub cylinders: usize,
    /// Operations drawn for the second and later cylinders.
    pub ops: Vec<CsgOp>,
    /// Radius range as fractions of `n`.
    pub radius: [f32; 2],
    /// Length range (full length, both caps) as fractions of `n`.
    pub length: [f32; 2],
}

impl Default for CsgConfig {
    fn default() -> Self {
        Self {
            resolution: 32,
            cylinders: 3,
            ops: vec![CsgOp::Union],
            radius: [0.06, 0.16],
            length: [0.4, 0.9],
        }
    }
}

/// One posed cylinder, in voxel coordinates (voxel centers at integers).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PosedCylinder {
    pub center: [f32; 3],
    /// Unit axis.
    pub axis: [f32; 3],
    pub radius: f32,
    pub half_length: f32,
}

impl PosedCylinder {
    fn isometry(&self) -> Isometry3<f32> {
        let axis = Vector3::from(self.axis);
        let rotation =
            UnitQuaternion::rotation_between(&Vector3::y(), &axis).unwrap_or_else(|| {
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI)
            });
        Isometry3::from_parts(Translation3::from(Vector3::from(self.center)), rotation)
    }

    /// Half the extent of the cylinder's bounding box along each axis.
    fn half_extents(&self) -> [f32; 3] {
        self.axis.map(|a| self.half_length * a.abs() + self.radius * (1.0 - a * a).max(0.0).sqrt())
    }
}

/// The occupancy grid of object `id`.
pub fn object(config: &CsgConfig, seed: u64, id: u32) -> Grid<bool> {
    let mut rng = object_rng(config, seed, id);
    let n = config.resolution;
    let mut solid: Option<Grid<bool>> = None;
    let mut placed: Vec<PosedCylinder> = Vec::with_capacity(config.cylinders);
    for _ in 0..config.cylinders {
        for _attempt in 0..=MAX_REDRAWS {
            let cylinder = draw_cylinder(config, &placed, &mut rng);
            let op = match solid {
                None => CsgOp::Union,
                Some(_) => config.ops[rng.random_range(0..config.ops.len())],
            };
            let shape = rasterize(&cylinder, n);
            let merged = match &solid {
                None => shape,
                Some(s) => combine(s, &shape, op),
            };
            if merged.as_slice().iter().any(|&b| b) {
                solid = Some(merged);
                placed.push(cylinder);
                break;
            }
        }
    }
    solid.unwrap_or_else(|| Grid::new(n))
}

/// Objects `ids`, in order, computed in parallel.
pub fn objects(config: &CsgConfig, seed: u64, ids: &[u32]) -> Vec<Grid<bool>> {
    ids.par_iter().map(|&id| object(config, seed, id)).collect()
}

fn object_rng(config: &CsgConfig, seed: u64, id: u32) -> ChaCha8Rng {
    let mut hasher = blake3::Hasher::new();
    hasher.update(b"pipeline csg_prior v1");
    hasher.update(&seed.to_le_bytes());
    hasher.update(&id.to_le_bytes());
    hasher.update(&(config.resolution as u64).to_le_bytes());
    ChaCha8Rng::from_seed(*hasher.finalize().as_bytes())
}

fn uniform(rng: &mut ChaCha8Rng, range: [f32; 2]) -> f32 {
    if range[1] > range[0] {
        rng.random_range(range[0]..=range[1])
    } else {
        range[0]
    }
}

fn draw_cylinder(
    config: &CsgConfig,
    placed: &[PosedCylinder],
    rng: &mut ChaCha8Rng,
) -> PosedCylinder {
    let n = config.resolution as f32;
    let radius = uniform(rng, config.radius) * n;
    let half_length = 0.5 * uniform(rng, config.length) * n;
    let z: f32 = rng.random_range(-1.0..=1.0);
    let phi: f32 = rng.random_range(0.0..std::f32::consts::TAU);
    let s = (1.0 - z * z).max(0.0).sqrt();
    let axis = [s * phi.cos(), s * phi.sin(), z];
    let middle = 0.5 * (n - 1.0);
    let center = if placed.is_empty() {
        [0, 1, 2].map(|_| middle + rng.random_range(-0.1..=0.1) * n)
    } else {
        let base = placed[rng.random_range(0..placed.len())];
        let t = rng.random_range(-1.0..=1.0) * base.half_length;
        [0, 1, 2].map(|i| base.center[i] + t * base.axis[i])
    };
    fit(PosedCylinder { center, axis, radius, half_length }, n)
}

/// Scale the cylinder down until its bounding box fits `[1, n − 2]³`, then move it inside.
fn fit(mut c: PosedCylinder, n: f32) -> PosedCylinder {
    let (lo, hi) = (1.0, n - 2.0);
    let room = 0.5 * (hi - lo);
    let widest = c.half_extents().into_iter().fold(0.0f32, f32::max);
    if widest > room {
        let scale = room / widest;
        c.radius *= scale;
        c.half_length *= scale;
    }
    let e = c.half_extents();
    for (center, e) in c.center.iter_mut().zip(e) {
        *center = center.clamp(lo + e, (hi - e).max(lo + e));
    }
    c
}

/// The voxels whose centers lie inside the cylinder.
pub fn rasterize(c: &PosedCylinder, n: usize) -> Grid<bool> {
    let shape = Cylinder::new(c.half_length, c.radius);
    let pose = c.isometry();
    let e = c.half_extents();
    let mut grid = Grid::<bool>::new(n);
    let range = |i: usize| {
        let lo = (c.center[i] - e[i]).floor().max(0.0) as usize;
        let hi = ((c.center[i] + e[i]).ceil() as usize).min(n - 1);
        lo..=hi
    };
    for z in range(2) {
        for y in range(1) {
            for x in range(0) {
                let p = Point3::new(x as f32, y as f32, z as f32);
                if shape.contains_point(&pose, &p) {
                    grid.set(x, y, z, true);
                }
            }
        }
    }
    grid
}

fn combine(a: &Grid<bool>, b: &Grid<bool>, op: CsgOp) -> Grid<bool> {
    let data = a
        .as_slice()
        .iter()
        .zip(b.as_slice())
        .map(|(&a, &b)| match op {
            CsgOp::Union => a || b,
            CsgOp::Difference => a && !b,
            CsgOp::Intersection => a && b,
        })
        .collect();
    Grid::from_vec(a.resolution(), data).expect("same resolution")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(g: &Grid<bool>) -> usize {
        g.as_slice().iter().filter(|&&b| b).count()
    }

    #[test]
    fn axis_aligned_cylinder_matches_the_analytic_voxel_set() {
        let c = PosedCylinder {
            center: [8.0, 8.0, 8.0],
            axis: [0.0, 0.0, 1.0],
            radius: 3.2,
            half_length: 4.5,
        };
        let g = rasterize(&c, 17);
        for z in 0..17 {
            for y in 0..17 {
                for x in 0..17 {
                    let (dx, dy, dz) = (x as f32 - 8.0, y as f32 - 8.0, z as f32 - 8.0);
                    let inside = dx * dx + dy * dy <= 3.2 * 3.2 && dz.abs() <= 4.5;
                    assert_eq!(*g.get(x, y, z), inside, "voxel ({x}, {y}, {z})");
                }
            }
        }
        // 37 centers within radius 3.2 of the axis, 9 layers.
        assert_eq!(count(&g), 37 * 9);
    }

    #[test]
    fn objects_keep_an_empty_border_and_are_not_empty() {
        let config = CsgConfig::default();
        let n = config.resolution;
        for id in 0..50 {
            let g = object(&config, 7, id);
            assert!(count(&g) > 0, "object {id} is empty");
            for z in 0..n {
                for y in 0..n {
                    for x in 0..n {
                        let border = [x, y, z].iter().any(|&c| c == 0 || c == n - 1);
                        assert!(!(border && *g.get(x, y, z)), "object {id} touches the border");
                    }
                }
            }
        }
    }

    #[test]
    fn volumes_are_sensible_and_varied() {
        let config = CsgConfig::default();
        let sizes: Vec<usize> = (0..40).map(|id| count(&object(&config, 1, id))).collect();
        let mean = sizes.iter().sum::<usize>() as f64 / sizes.len() as f64;
        // A single cylinder of the mean radius and length fills about π·(0.11n)²·0.65n ≈ 810 voxels.
        assert!((500.0..6000.0).contains(&mean), "mean volume {mean}");
        assert!(sizes.iter().collect::<std::collections::BTreeSet<_>>().len() > 30);
    }

    #[test]
    fn same_seed_same_object_and_independent_of_order_or_threads() {
        let config = CsgConfig::default();
        let ids: Vec<u32> = (0..16).collect();
        let all = objects(&config, 3, &ids);
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let serial = one.install(|| objects(&config, 3, &ids));
        assert_eq!(all, serial);
        assert_eq!(object(&config, 3, 11), all[11]);
        assert_ne!(object(&config, 4, 11), all[11]);
    }

    #[test]
    fn difference_and_intersection_never_leave_an_empty_solid() {
        for ops in [vec![CsgOp::Difference], vec![CsgOp::Intersection]] {
            let config = CsgConfig { ops, ..CsgConfig::default() };
            let union = CsgConfig::default();
            let mut smaller = 0;
            for id in 0..20 {
                let g = object(&config, 5, id);
                assert!(count(&g) > 0);
                if count(&g) < count(&object(&union, 5, id)) {
                    smaller += 1;
                }
            }
            assert!(smaller >= 15, "{:?}: only {smaller} of 20 smaller than the union", config.ops);
        }
    }
}
