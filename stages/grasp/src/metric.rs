//! The Ferrari–Canny ε of a set of contacts: friction-cone wrenches (plus torsional wrenches
//! for soft fingers) and the depth of the origin inside their 6-D convex hull.

use nalgebra::Vector3;

use crate::hull;
use crate::params::ContactModel;

/// One contact of a closed grasp: where, the inward surface normal, and the direction its jaw
/// travelled.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contact {
    pub point: Vector3<f64>,
    pub inward_normal: Vector3<f64>,
    pub in_direction: Vector3<f64>,
}

/// ε for contacts with unit normal force each (see [`ferrari_canny_with_forces`]).
pub fn ferrari_canny(
    contacts: &[Vector3<f64>],
    inward_normals: &[Vector3<f64>],
    com: &Vector3<f64>,
    model: &ContactModel,
) -> f64 {
    let forces = vec![1.0; contacts.len()];
    ferrari_canny_with_forces(contacts, inward_normals, &forces, com, model)
}

/// ε of the contacts at `contacts` with inward normals `inward_normals` (normalized here) and
/// per-contact normal force `normal_forces`, about the center of mass `com`: the distance from
/// the origin to the boundary of the convex hull of the scaled wrenches, 0 when the origin is
/// not strictly inside or the wrenches span fewer than 6 dimensions. Mismatched lengths,
/// zero-length normals and non-finite input give 0 (the `ferrari_canny` stage reports them as
/// errors before calling this).
pub fn ferrari_canny_with_forces(
    contacts: &[Vector3<f64>],
    inward_normals: &[Vector3<f64>],
    normal_forces: &[f64],
    com: &Vector3<f64>,
    model: &ContactModel,
) -> f64 {
    match wrenches(contacts, inward_normals, normal_forces, com, model) {
        Some(w) => hull::origin_depth(&w),
        None => 0.0,
    }
}

/// The normal force of each contact of a closed grasp for friction `mu`: λᵢ = max(d·nᵢ, 0), or
/// `None` when a contact slips (μ·λᵢ below the tangential part of its closing direction).
pub fn normal_forces(contacts: &[Contact], mu: f64) -> Option<Vec<f64>> {
    contacts
        .iter()
        .map(|c| {
            let d = c.in_direction;
            let n = c.inward_normal;
            let along = d.dot(&n);
            let lambda = along.max(0.0);
            let tangential = (d - along * n).norm();
            (mu * lambda >= tangential).then_some(lambda)
        })
        .collect()
}

/// ε of a closed grasp: the slip test, then [`ferrari_canny_with_forces`] with the normal forces.
pub fn grasp_epsilon(contacts: &[Contact], com: &Vector3<f64>, model: &ContactModel) -> f64 {
    let Some(forces) = normal_forces(contacts, model.friction) else {
        return 0.0;
    };
    let points: Vec<_> = contacts.iter().map(|c| c.point).collect();
    let normals: Vec<_> = contacts.iter().map(|c| c.inward_normal).collect();
    ferrari_canny_with_forces(&points, &normals, &forces, com, model)
}

/// Two unit tangents of the unit normal `n`: t₁ = normalize(eₓ − (eₓ·n)n) (e_y when `n` is
/// nearly parallel to eₓ), t₂ = n × t₁.
pub fn tangents(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let project = |e: Vector3<f64>| e - e.dot(n) * n;
    let mut t1 = project(Vector3::x());
    if t1.norm() < 1e-6 {
        t1 = project(Vector3::y());
    }
    let t1 = t1.normalize();
    (t1, n.cross(&t1))
}

/// The wrench points in ℝ⁶, or `None` for invalid input.
pub fn wrenches(
    contacts: &[Vector3<f64>],
    inward_normals: &[Vector3<f64>],
    normal_forces: &[f64],
    com: &Vector3<f64>,
    model: &ContactModel,
) -> Option<Vec<[f64; 6]>> {
    if contacts.len() != inward_normals.len() || contacts.len() != normal_forces.len() {
        return None;
    }
    let mu = model.friction;
    let s = model.torque_scaling;
    let m = model.cone_edges.max(1) as usize;
    let torsion = std::f64::consts::PI * model.finger_radius.powi(2) * mu;
    let per_contact = m + if model.soft_fingers { 2 } else { 0 };
    let mut out = Vec::with_capacity(contacts.len() * per_contact);
    for ((c, n), &lambda) in contacts.iter().zip(inward_normals).zip(normal_forces) {
        let norm = n.norm();
        if norm.is_nan() || norm <= 0.0 || !lambda.is_finite() || !c.iter().all(|x| x.is_finite()) {
            return None;
        }
        let n = n / norm;
        let (t1, t2) = tangents(&n);
        let r = c - com;
        for j in 0..m {
            let angle = 2.0 * std::f64::consts::PI * j as f64 / m as f64;
            let f = n + mu * (angle.cos() * t1 + angle.sin() * t2);
            let tau = r.cross(&f);
            out.push([
                lambda * f.x,
                lambda * f.y,
                lambda * f.z,
                s * lambda * tau.x,
                s * lambda * tau.y,
                s * lambda * tau.z,
            ]);
        }
        if model.soft_fingers {
            let t = s * torsion * lambda * n;
            out.push([0.0, 0.0, 0.0, t.x, t.y, t.z]);
            out.push([0.0, 0.0, 0.0, -t.x, -t.y, -t.z]);
        }
    }
    if !com.iter().all(|x| x.is_finite()) {
        return None;
    }
    Some(out)
}
