//! The `ferrari_canny` stage kind: the deterministic Ferrari–Canny ε of given contacts (any
//! number per row) with the contact-model parameters, for people who have their own grasps.

use std::sync::Arc;

use arrow::array::{ArrayRef, UInt32Array};
use arrow::datatypes::{DataType, Field};
use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use grasp::{ferrari_canny_with_forces, ContactModel};
use rayon::prelude::*;

use crate::artifacts::{contacts, scores, CONTACTS, SCORES};

/// The `ferrari_canny` kind.
pub struct FerrariCanny;

impl StageKind for FerrariCanny {
    type Params = ContactModel;
    const KIND: &'static str = "ferrari_canny";
    const VERSION: u32 = 1;
    const DOC: &'static str = "Ferrari–Canny ε (largest wrench ball in the hull of the contact \
        wrenches) of given contacts with inward normals";
    const INPUTS: &'static [Port] = &[Port::new(
        "contacts",
        CONTACTS,
        "contact sets: points, inward normals, optional normal_force and com",
    )];
    const OUTPUTS: &'static [Port] =
        &[Port::new("scores", SCORES, "per contact set: score (ε) and contacts (their number)")];

    fn validate(params: &ContactModel) -> Result<(), ParamError> {
        params.validate().map_err(|e| ParamError::new(e.name, e.message))
    }

    fn run(params: &ContactModel, ctx: &Context) -> Result<Outputs, StageError> {
        let sets = contacts::from_table(ctx.table("contacts")?)
            .map_err(|e| StageError::bad_input("contacts", e.to_string()))?;
        let eps: Vec<f64> = sets
            .par_iter()
            .map(|s| {
                ferrari_canny_with_forces(&s.contacts, &s.normals, &s.normal_forces, &s.com, params)
            })
            .collect();
        let ids: Vec<u32> = sets.iter().map(|s| s.id).collect();
        let counts: ArrayRef = Arc::new(UInt32Array::from(
            sets.iter().map(|s| s.contacts.len() as u32).collect::<Vec<_>>(),
        ));
        let table = scores::to_table(
            &ids,
            &eps,
            vec![(Field::new("contacts", DataType::UInt32, false), counts)],
        );
        Ok(Outputs::from([("scores".to_string(), Artifact::Table(table))]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::artifacts::contacts::ContactSet;
    use nalgebra::Vector3;

    fn antipodal(id: u32, offset: f64) -> ContactSet {
        ContactSet {
            id,
            contacts: vec![Vector3::new(offset, 0.0, -0.02), Vector3::new(offset, 0.0, 0.02)],
            normals: vec![Vector3::z(), -Vector3::z()],
            normal_forces: vec![1.0, 1.0],
            com: Vector3::zeros(),
        }
    }

    fn run(sets: &[ContactSet], with: serde_json::Value) -> Result<Vec<(u32, f64)>, StageError> {
        let params: ContactModel = serde_json::from_value(with).unwrap();
        let ctx = Context::for_test(
            [("contacts".to_string(), Artifact::Table(contacts::to_table(sets)))],
            0,
        );
        let out = FerrariCanny::run(&params, &ctx)?;
        match &out["scores"] {
            Artifact::Table(t) => Ok(scores::from_table(t).unwrap()),
            Artifact::File(_) => panic!("expected a table"),
        }
    }

    #[test]
    fn reproduces_the_spec_table() {
        let got = run(
            &[antipodal(1, 0.0), antipodal(2, 0.005)],
            serde_json::json!({ "torque_scaling": 50.0 }),
        )
        .unwrap();
        assert_eq!(got[0].0, 1);
        assert!((got[0].1 / 1.963456e-3 - 1.0).abs() < 1e-6, "{got:?}");
        assert!((got[1].1 / 1.903075e-3 - 1.0).abs() < 1e-6, "{got:?}");
        let hard = run(&[antipodal(1, 0.0)], serde_json::json!({ "soft_fingers": false })).unwrap();
        assert_eq!(hard[0].1, 0.0);
    }

    #[test]
    fn bad_rows_are_errors_naming_the_row() {
        let mut bad = antipodal(3, 0.0);
        bad.normals[0] = Vector3::zeros();
        let err = run(&[antipodal(1, 0.0), bad], serde_json::json!({})).unwrap_err();
        assert_eq!(err.to_string(), "input `contacts`: row 1 (id 3): normal 0 has zero length");
    }
}
