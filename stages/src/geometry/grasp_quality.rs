//! The `grasp_quality` stage kind: Dex-Net's mean robust Ferrari–Canny quality of each mesh
//! (`specs/grasp-quality.md`), parallel over objects. Bad meshes score 0 with a `reason`.

use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, StringArray, UInt32Array};
use arrow::datatypes::{DataType, Field};
use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use grasp::{evaluate_object, GraspParams, ObjectQuality};
use rayon::prelude::*;

use crate::artifacts::{grasps, meshes, scores, GRASPS, MESHES, SCORES};

/// The `grasp_quality` kind.
pub struct GraspQuality;

impl StageKind for GraspQuality {
    type Params = GraspParams;
    const KIND: &'static str = "grasp_quality";
    const VERSION: u32 = 1;
    const DOC: &'static str = "mean robust Ferrari–Canny quality (Dex-Net) over antipodal \
        parallel-jaw grasps sampled on each mesh";
    const INPUTS: &'static [Port] = &[Port::new("meshes", MESHES, "the objects, in any units")];
    const STREAMED_INPUTS: &'static [&'static str] = &["meshes"];
    const OUTPUTS: &'static [Port] = &[
        Port::new(
            "scores",
            SCORES,
            "per object: score (mean robust quality), grasps, nominal_mean, robust_mean, reason",
        ),
        Port::new(
            "grasps",
            GRASPS,
            "per grasp: id, grasp, contacts, inward normals, nominal and robust ε, zero_samples",
        ),
    ];

    fn validate(params: &GraspParams) -> Result<(), ParamError> {
        params.validate().map_err(|e| ParamError::new(e.name, e.message))
    }

    fn run(params: &GraspParams, ctx: &Context) -> Result<Outputs, StageError> {
        // Meshes row group by row group (memory grows with a row group, not with the table).
        // A mesh with NaN coordinates scores 0 with its reason instead of failing the table.
        let reader = ctx.table_reader("meshes")?;
        let progress = ctx.progress();
        progress.set_total(reader.num_rows() as u64);
        let seed = ctx.seed();
        let mut results: Vec<ObjectQuality> = Vec::with_capacity(reader.num_rows());
        for part in reader.parts() {
            let objects =
                meshes::from_table_allowing_non_finite(&part?).map_err(|e| e.at_port("meshes"))?;
            results.par_extend(objects.par_iter().map(|(id, mesh)| {
                let q = evaluate_object(mesh, params, seed, *id);
                progress.advance(1);
                q
            }));
        }
        let mut out = Outputs::new();
        out.insert("scores".into(), Artifact::Table(scores_table(&results)));
        out.insert("grasps".into(), Artifact::Table(grasps::to_table(&results)));
        Ok(out)
    }
}

/// The scores table of evaluated objects.
pub fn scores_table(results: &[ObjectQuality]) -> arrow::record_batch::RecordBatch {
    let ids: Vec<u32> = results.iter().map(|q| q.object_id).collect();
    let score: Vec<f64> = results.iter().map(|q| q.score).collect();
    let column = |f: fn(&ObjectQuality) -> f64| -> ArrayRef {
        Arc::new(Float64Array::from(results.iter().map(f).collect::<Vec<_>>()))
    };
    let details = vec![
        (
            Field::new("grasps", DataType::UInt32, false),
            Arc::new(UInt32Array::from(results.iter().map(|q| q.grasps as u32).collect::<Vec<_>>()))
                as ArrayRef,
        ),
        (Field::new("nominal_mean", DataType::Float64, false), column(|q| q.nominal_mean)),
        (Field::new("robust_mean", DataType::Float64, false), column(|q| q.robust_mean)),
        (
            Field::new("reason", DataType::Utf8, true),
            Arc::new(StringArray::from(
                results.iter().map(|q| q.reason.as_deref()).collect::<Vec<_>>(),
            )),
        ),
    ];
    scores::to_table(&ids, &score, details)
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::{Array, AsArray};
    use arrow::datatypes::{Float64Type, UInt32Type};
    use geometry::Mesh;
    use grasp::shapes::icosphere;

    fn run(meshes: &[(u32, Mesh)], with: serde_json::Value) -> Outputs {
        let params: GraspParams = serde_json::from_value(with).unwrap();
        let ctx = Context::for_test(
            [("meshes".to_string(), Artifact::Table(meshes::to_table(meshes)))],
            7,
        );
        GraspQuality::run(&params, &ctx).unwrap()
    }

    fn table(out: &Outputs, port: &str) -> arrow::record_batch::RecordBatch {
        match &out[port] {
            Artifact::Table(t) => t.clone(),
            Artifact::File(_) => panic!("expected a table"),
        }
    }

    #[test]
    fn scores_and_grasps_tables() {
        let sphere = icosphere(10.0, [16.0; 3], 3);
        let open = Mesh { faces: sphere.faces[..10].to_vec(), ..sphere.clone() };
        let out = run(&[(4, sphere), (9, open)], serde_json::json!({ "samples": 25, "grasps": 4 }));
        let s = table(&out, "scores");
        let ids: Vec<u32> =
            s.column_by_name("id").unwrap().as_primitive::<UInt32Type>().values().to_vec();
        assert_eq!(ids, vec![4, 9]);
        let score = s.column_by_name("score").unwrap().as_primitive::<Float64Type>();
        assert!(score.value(0) > 0.0);
        assert_eq!(score.value(1), 0.0);
        let reason = s.column_by_name("reason").unwrap().as_string::<i32>();
        assert!(reason.is_null(0));
        assert!(reason.value(1).starts_with("open mesh"));
        let grasps = s.column_by_name("grasps").unwrap().as_primitive::<UInt32Type>();
        assert_eq!((grasps.value(0), grasps.value(1)), (4, 0));
        let g = table(&out, "grasps");
        assert_eq!(g.num_rows(), 4);
        let robust = g.column_by_name("robust").unwrap().as_primitive::<Float64Type>();
        let mean = robust.values().iter().sum::<f64>() / 4.0;
        assert!((mean - score.value(0)).abs() < 1e-15);
        // Contacts are in the input frame: on the sphere of radius 10 around (16, 16, 16).
        let contacts = g.column_by_name("contacts").unwrap().as_list::<i32>();
        let first = contacts.value(0);
        let xyz = first.as_fixed_size_list().values().as_primitive::<Float64Type>();
        let r = ((xyz.value(0) - 16.0).powi(2)
            + (xyz.value(1) - 16.0).powi(2)
            + (xyz.value(2) - 16.0).powi(2))
        .sqrt();
        assert!((r - 10.0).abs() < 0.1, "radius {r}");
    }

    #[test]
    fn a_non_finite_mesh_scores_zero_with_its_reason_and_the_rest_are_scored() {
        let sphere = icosphere(10.0, [16.0; 3], 3);
        let mut broken = sphere.clone();
        broken.vertices[5][1] = f32::NAN;
        let out =
            run(&[(1, broken), (2, sphere)], serde_json::json!({ "samples": 5, "grasps": 2 }));
        let s = table(&out, "scores");
        let score = s.column_by_name("score").unwrap().as_primitive::<Float64Type>();
        assert_eq!(score.value(0), 0.0);
        assert!(score.value(1) > 0.0);
        let reason = s.column_by_name("reason").unwrap().as_string::<i32>();
        assert_eq!(reason.value(0), "non-finite vertex coordinates");
        assert!(reason.is_null(1));
    }

    #[test]
    fn params_are_validated_by_name() {
        let bad = GraspParams { samples: 0, ..Default::default() };
        assert_eq!(GraspQuality::validate(&bad).unwrap_err().path, "samples");
        GraspQuality::validate(&GraspParams::default()).unwrap();
    }
}
