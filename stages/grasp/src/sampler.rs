//! Parallel-jaw grasps: closing the jaws on an object, and Dex-Net 1.0's antipodal rejection
//! sampler.

use nalgebra::Vector3;
use rand::seq::SliceRandom;
use rand::Rng;

use crate::metric::{tangents, Contact};
use crate::object::Object;
use crate::params::GraspParams;

/// How far back along the approach axis the jaws must be free of the object (m).
pub const APPROACH_DISTANCE: f64 = 0.1;

/// The gripper's closing (minimum) width (m); crossings closer than the numerical floor
/// `1e-6 · max_width` count as the same point.
pub const MIN_WIDTH: f64 = 0.0;

/// A parallel-jaw grasp: a center and a unit axis; the jaws open to `max_width`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grasp {
    pub center: Vector3<f64>,
    pub axis: Vector3<f64>,
}

impl Grasp {
    /// The jaw endpoints g₁ = x − (w/2)v and g₂ = x + (w/2)v.
    pub fn endpoints(&self, width: f64) -> [Vector3<f64>; 2] {
        let h = self.axis * (width / 2.0);
        [self.center - h, self.center + h]
    }

    /// Close the jaws: jaw 1 travels from g₁ along +v, jaw 2 from g₂ along −v, each for w/2;
    /// each contact is the first surface hit. `None` when a jaw hits nothing.
    pub fn close(&self, object: &Object, width: f64) -> Option<[Contact; 2]> {
        let [g1, g2] = self.endpoints(width);
        let v = self.axis;
        let c1 = object.first_hit(&g1, &v, width / 2.0)?;
        let c2 = object.first_hit(&g2, &-v, width / 2.0)?;
        Some([
            Contact { point: c1.point, inward_normal: -c1.outward_normal, in_direction: v },
            Contact { point: c2.point, inward_normal: -c2.outward_normal, in_direction: -v },
        ])
    }

    /// The approach axis x_g = normalize(v_y, −v_x, 0), or eₓ when v ∥ z.
    pub fn approach_axis(&self) -> Vector3<f64> {
        let a = Vector3::new(self.axis.y, -self.axis.x, 0.0);
        let n = a.norm();
        if n > 1e-12 {
            a / n
        } else {
            Vector3::x()
        }
    }
}

/// A sampled grasp with the contacts its jaws make.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampledGrasp {
    pub grasp: Grasp,
    pub contacts: [Contact; 2],
}

/// Up to `params.grasps` antipodal grasps by rejection sampling (passes of
/// `surface_points × tries_per_point` tries until enough are collected, at most `max_passes`;
/// then shuffled and truncated).
pub fn sample_grasps(
    object: &Object,
    params: &GraspParams,
    rng: &mut impl Rng,
) -> Vec<SampledGrasp> {
    let want = params.grasps as usize;
    let mut found = Vec::new();
    for _ in 0..params.max_passes {
        for _ in 0..params.surface_points {
            let x1 = object.sample_surface(rng);
            for _ in 0..params.tries_per_point {
                if let Some(g) = try_grasp(object, params, &x1.point, &x1.outward_normal, rng) {
                    found.push(g);
                }
            }
        }
        if found.len() >= want {
            break;
        }
    }
    found.shuffle(rng);
    found.truncate(want);
    found
}

fn try_grasp(
    object: &Object,
    params: &GraspParams,
    x1: &Vector3<f64>,
    n_out: &Vector3<f64>,
    rng: &mut impl Rng,
) -> Option<SampledGrasp> {
    let w = params.max_width;
    let (t1, t2) = tangents(n_out);
    let theta = rng.random::<f64>() * 2.0 * std::f64::consts::PI;
    let rho = params.sampling_friction * rng.random::<f64>();
    let mut v = -(n_out + rho * (theta.cos() * t1 + theta.sin() * t2)).normalize();
    if rng.random::<bool>() {
        v = -v;
    }
    // The farthest crossing along the line within the jaw span: the first hit coming back.
    let far = x1 + w * v;
    let c2 = object.first_hit(&far, &-v, w)?;
    let span = (c2.point - x1).norm();
    if span <= MIN_WIDTH.max(1e-6 * w) {
        return None;
    }
    let grasp = Grasp { center: (x1 + c2.point) / 2.0, axis: (c2.point - x1) / span };
    let contacts = grasp.close(object, w)?;
    let back = -grasp.approach_axis();
    if grasp.endpoints(w).iter().any(|g| object.hits(g, &back, APPROACH_DISTANCE)) {
        return None;
    }
    if (x1 - contacts[1].point).norm() < params.min_contact_dist {
        return None;
    }
    let max_angle = params.sampling_friction.atan();
    let antipodal = |c: &Contact, other: &Contact| {
        let line = other.point - c.point;
        let len = line.norm();
        len > 0.0 && (c.inward_normal.dot(&line) / len).clamp(-1.0, 1.0).acos() <= max_angle
    };
    if !antipodal(&contacts[0], &contacts[1]) || !antipodal(&contacts[1], &contacts[0]) {
        return None;
    }
    Some(SampledGrasp { grasp, contacts })
}
