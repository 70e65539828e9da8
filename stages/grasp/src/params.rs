//! Every parameter of the spec, with its default, named as in the spec's "Parameter names".
//! The doc comments become the help text of `pipeline stages`.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The parameters of the mean robust grasp quality (`grasp_quality`, and `pg_finetune`'s grasp
/// quality function). Lengths are in metres, angles in radians.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct GraspParams {
    /// Grasps K sampled per object (antipodal rejection sampling); the score is the mean of
    /// their robust qualities.
    pub grasps: u32,
    /// Points drawn uniformly by area on the surface in each sampling pass.
    pub surface_points: u32,
    /// Grasp axes tried per surface point.
    pub tries_per_point: u32,
    /// Sampling passes at most, until `grasps` grasps are collected.
    pub max_passes: u32,
    /// Friction coefficient μ_s of the sampling cone and of the antipodality test.
    pub sampling_friction: f64,
    /// Grasps whose first sampled point lies closer than this to the second contact are
    /// rejected (m).
    pub min_contact_dist: f64,
    /// Opening width of the parallel-jaw gripper (m).
    pub max_width: f64,
    /// The object is centered and scaled uniformly so that its smallest bounding-box side has
    /// this length (m).
    pub object_min_side: f64,
    /// Friction coefficient μ of the contact model.
    pub friction: f64,
    /// Edges of the linearized friction cone at each contact.
    pub cone_edges: u32,
    /// Soft-finger contacts: add the torsional friction wrenches ±π·r²·μ·n.
    pub soft_fingers: bool,
    /// Radius r of the soft-finger contact patch (m).
    pub finger_radius: f64,
    /// Torque scaling s: the torque rows of the wrenches are multiplied by s (1/m).
    pub torque_scaling: f64,
    /// Monte-Carlo samples N per grasp for the robust quality.
    pub samples: u32,
    /// Standard deviation of the gripper center perturbation, per axis (m).
    pub sigma_gripper_translation: f64,
    /// Standard deviation of the gripper axis rotation, per axis of the rotation vector (rad).
    pub sigma_gripper_rotation: f64,
    /// Standard deviation of the object translation, per axis (m).
    pub sigma_object_translation: f64,
    /// Standard deviation of the object rotation, per axis of the rotation vector (rad).
    pub sigma_object_rotation: f64,
    /// Standard deviation of the friction coefficient (the perturbed μ is clipped at 0).
    pub sigma_friction: f64,
}

impl Default for GraspParams {
    fn default() -> Self {
        Self {
            grasps: 10,
            surface_points: 100,
            tries_per_point: 2,
            max_passes: 5,
            sampling_friction: 0.5,
            min_contact_dist: 0.0025,
            max_width: 0.05,
            object_min_side: 0.04,
            friction: 0.5,
            cone_edges: 8,
            soft_fingers: true,
            finger_radius: 0.005,
            torque_scaling: 1000.0,
            samples: 25,
            sigma_gripper_translation: 0.005,
            sigma_gripper_rotation: 0.001,
            sigma_object_translation: 0.01,
            sigma_object_rotation: 0.01,
            sigma_friction: 0.316,
        }
    }
}

/// A parameter outside its range.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct InvalidParam {
    /// The parameter's name.
    pub name: &'static str,
    pub message: String,
}

fn check(ok: bool, name: &'static str, message: &str) -> Result<(), InvalidParam> {
    if ok {
        Ok(())
    } else {
        Err(InvalidParam { name, message: message.to_string() })
    }
}

fn non_negative(x: f64, name: &'static str) -> Result<(), InvalidParam> {
    check(x.is_finite() && x >= 0.0, name, "must be a finite number ≥ 0")
}

fn positive(x: f64, name: &'static str) -> Result<(), InvalidParam> {
    check(x.is_finite() && x > 0.0, name, "must be a finite number > 0")
}

impl GraspParams {
    /// Range checks beyond what the types express.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        check(self.grasps >= 1, "grasps", "must be at least 1")?;
        check(self.surface_points >= 1, "surface_points", "must be at least 1")?;
        check(self.tries_per_point >= 1, "tries_per_point", "must be at least 1")?;
        check(self.max_passes >= 1, "max_passes", "must be at least 1")?;
        check(self.samples >= 1, "samples", "must be at least 1")?;
        non_negative(self.sampling_friction, "sampling_friction")?;
        non_negative(self.min_contact_dist, "min_contact_dist")?;
        positive(self.max_width, "max_width")?;
        positive(self.object_min_side, "object_min_side")?;
        non_negative(self.sigma_gripper_translation, "sigma_gripper_translation")?;
        non_negative(self.sigma_gripper_rotation, "sigma_gripper_rotation")?;
        non_negative(self.sigma_object_translation, "sigma_object_translation")?;
        non_negative(self.sigma_object_rotation, "sigma_object_rotation")?;
        non_negative(self.sigma_friction, "sigma_friction")?;
        self.contact_model().validate()
    }

    /// The contact-model subset used by the Ferrari–Canny ε.
    pub fn contact_model(&self) -> ContactModel {
        ContactModel {
            friction: self.friction,
            cone_edges: self.cone_edges,
            soft_fingers: self.soft_fingers,
            finger_radius: self.finger_radius,
            torque_scaling: self.torque_scaling,
        }
    }
}

/// The contact model of the Ferrari–Canny ε: the parameters of the `ferrari_canny` stage.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ContactModel {
    /// Friction coefficient μ.
    pub friction: f64,
    /// Edges of the linearized friction cone at each contact.
    pub cone_edges: u32,
    /// Soft-finger contacts: add the torsional friction wrenches ±π·r²·μ·n.
    pub soft_fingers: bool,
    /// Radius r of the soft-finger contact patch (m).
    pub finger_radius: f64,
    /// Torque scaling s: the torque rows of the wrenches are multiplied by s (1/m).
    pub torque_scaling: f64,
}

impl Default for ContactModel {
    fn default() -> Self {
        GraspParams::default().contact_model()
    }
}

impl ContactModel {
    pub fn validate(&self) -> Result<(), InvalidParam> {
        non_negative(self.friction, "friction")?;
        check(self.cone_edges >= 3, "cone_edges", "must be at least 3")?;
        check(self.cone_edges <= 1024, "cone_edges", "must be at most 1024")?;
        non_negative(self.finger_radius, "finger_radius")?;
        positive(self.torque_scaling, "torque_scaling")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_spec_values_and_round_trip() {
        let p = GraspParams::default();
        assert_eq!((p.grasps, p.samples, p.cone_edges), (10, 25, 8));
        assert_eq!(p.sigma_friction, 0.316);
        p.validate().unwrap();
        let parsed: GraspParams = serde_json::from_str("{}").unwrap();
        assert_eq!(parsed, p);
        let parsed: GraspParams = serde_json::from_str(r#"{"samples": 3}"#).unwrap();
        assert_eq!(parsed.samples, 3);
        assert!(serde_json::from_str::<GraspParams>(r#"{"sample": 3}"#).is_err());
    }

    #[test]
    fn out_of_range_values_name_the_parameter() {
        let p = GraspParams { cone_edges: 2, ..Default::default() };
        assert_eq!(p.validate().unwrap_err().name, "cone_edges");
        let p = GraspParams { max_width: -1.0, ..Default::default() };
        assert_eq!(p.validate().unwrap_err().name, "max_width");
        let p = GraspParams { friction: f64::NAN, ..Default::default() };
        assert_eq!(p.validate().unwrap_err().name, "friction");
    }
}
