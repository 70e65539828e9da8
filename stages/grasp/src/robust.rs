//! The robust quality of a grasp (the mean ε over Monte-Carlo perturbations of gripper pose,
//! object pose and friction) and the mean robust quality of an object.

use geometry::Mesh;
use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::metric::grasp_epsilon;
use crate::object::Object;
use crate::params::{ContactModel, GraspParams};
use crate::sampler::{sample_grasps, Grasp};

/// One sampled grasp of an object and its qualities. Contacts are in the input mesh's frame;
/// the qualities are computed in the prepared frame (metres, centered at the bounding-box
/// center).
#[derive(Clone, Debug, PartialEq)]
pub struct GraspRecord {
    pub contacts: [Vector3<f64>; 2],
    pub inward_normals: [Vector3<f64>; 2],
    /// ε of the unperturbed grasp.
    pub nominal: f64,
    /// Mean ε over the perturbed samples.
    pub robust: f64,
    /// Perturbed samples that scored 0.
    pub zero_samples: u32,
}

/// The quality of one object.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectQuality {
    pub object_id: u32,
    /// The mean robust quality over the grasps (0 without grasps).
    pub score: f64,
    /// Grasps found (at most `params.grasps`).
    pub grasps: usize,
    pub nominal_mean: f64,
    pub robust_mean: f64,
    /// Why the object scores 0 without being evaluated (bad mesh, no grasp found), if it does.
    pub reason: Option<String>,
    pub grasp_rows: Vec<GraspRecord>,
}

impl ObjectQuality {
    fn failed(object_id: u32, reason: String) -> Self {
        Self {
            object_id,
            score: 0.0,
            grasps: 0,
            nominal_mean: 0.0,
            robust_mean: 0.0,
            reason: Some(reason),
            grasp_rows: Vec::new(),
        }
    }
}

/// The generator of object `object_id` under stage seed `seed`: ChaCha8 keyed by blake3 of both.
pub fn object_rng(seed: u64, object_id: u32) -> ChaCha8Rng {
    let mut h = blake3::Hasher::new();
    h.update(b"grasp_quality");
    h.update(&seed.to_le_bytes());
    h.update(&object_id.to_le_bytes());
    ChaCha8Rng::from_seed(*h.finalize().as_bytes())
}

/// The mean robust Ferrari–Canny quality of `mesh` (any units: it is rescaled). Never panics on
/// bad meshes: they score 0 with a `reason`.
pub fn evaluate_object(
    mesh: &Mesh,
    params: &GraspParams,
    seed: u64,
    object_id: u32,
) -> ObjectQuality {
    let object = match Object::new(mesh, params.object_min_side) {
        Ok(o) => o,
        Err(reason) => return ObjectQuality::failed(object_id, reason),
    };
    let mut rng = object_rng(seed, object_id);
    let sampled = sample_grasps(&object, params, &mut rng);
    if sampled.is_empty() {
        return ObjectQuality::failed(object_id, "no antipodal grasp found".into());
    }
    let model = params.contact_model();
    let rows: Vec<GraspRecord> = sampled
        .iter()
        .map(|s| {
            let nominal = grasp_epsilon(&s.contacts, &Vector3::zeros(), &model);
            let (robust, zero_samples) = robust_quality(&object, &s.grasp, params, &mut rng);
            GraspRecord {
                contacts: s.contacts.map(|c| object.to_input_frame(&c.point)),
                inward_normals: s.contacts.map(|c| c.inward_normal),
                nominal,
                robust,
                zero_samples,
            }
        })
        .collect();
    let n = rows.len() as f64;
    let robust_mean = rows.iter().map(|r| r.robust).sum::<f64>() / n;
    let nominal_mean = rows.iter().map(|r| r.nominal).sum::<f64>() / n;
    ObjectQuality {
        object_id,
        score: robust_mean,
        grasps: rows.len(),
        nominal_mean,
        robust_mean,
        reason: None,
        grasp_rows: rows,
    }
}

/// ε of `grasp` on `object` (contacts from closing the jaws; 0 when a jaw misses).
pub fn grasp_quality(object: &Object, grasp: &Grasp, width: f64, model: &ContactModel) -> f64 {
    match grasp.close(object, width) {
        Some(contacts) => grasp_epsilon(&contacts, &Vector3::zeros(), model),
        None => 0.0,
    }
}

/// The mean ε over `params.samples` perturbations of `grasp`, and how many scored 0.
pub fn robust_quality(
    object: &Object,
    grasp: &Grasp,
    params: &GraspParams,
    rng: &mut impl Rng,
) -> (f64, u32) {
    let base = params.contact_model();
    let mut sum = 0.0;
    let mut zeros = 0;
    for _ in 0..params.samples {
        let gripper_shift = normal3(rng) * params.sigma_gripper_translation;
        let gripper_turn = Rotation3::new(normal3(rng) * params.sigma_gripper_rotation);
        let object_turn = Rotation3::new(normal3(rng) * params.sigma_object_rotation);
        let object_shift = normal3(rng) * params.sigma_object_translation;
        let dmu: f64 = rng.sample(StandardNormal);
        let friction = (params.friction + params.sigma_friction * dmu).max(0.0);
        // The perturbed gripper in the world, mapped into the moved object's frame.
        let center = grasp.center + gripper_shift;
        let axis = gripper_turn * grasp.axis;
        let inverse = object_turn.inverse();
        let local =
            Grasp { center: inverse * (center - object_shift), axis: (inverse * axis).normalize() };
        let model = ContactModel { friction, ..base };
        let q = grasp_quality(object, &local, params.max_width, &model);
        if q == 0.0 {
            zeros += 1;
        }
        sum += q;
    }
    (sum / params.samples as f64, zeros)
}

fn normal3(rng: &mut impl Rng) -> Vector3<f64> {
    let x: f64 = rng.sample(StandardNormal);
    let y: f64 = rng.sample(StandardNormal);
    let z: f64 = rng.sample(StandardNormal);
    Vector3::new(x, y, z)
}
