//! The `grasps` artifact of `grasp_quality`: one row per sampled grasp, so that a user can see
//! where the planner would grasp.
//!
//! | column | type | content |
//! |---|---|---|
//! | `id` | `uint32` | object id |
//! | `grasp` | `uint32` | grasp index within the object |
//! | `contacts` | `list<fixed_size_list<float64, 3>>` | the two jaw contacts, in the input mesh's frame |
//! | `normals` | `list<fixed_size_list<float64, 3>>` | their inward unit normals |
//! | `nominal` | `float64` | ε of the unperturbed grasp |
//! | `robust` | `float64` | mean ε over the perturbed samples |
//! | `zero_samples` | `uint32` | perturbed samples that scored 0 |

use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, UInt32Array};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use grasp::ObjectQuality;
use nalgebra::Vector3;

use super::contacts::{points_column, points_type};

/// The grasps table of evaluated objects, in object order.
pub fn to_table(objects: &[ObjectQuality]) -> RecordBatch {
    let rows: Vec<(u32, u32, &grasp::GraspRecord)> = objects
        .iter()
        .flat_map(|o| o.grasp_rows.iter().enumerate().map(|(i, g)| (o.object_id, i as u32, g)))
        .collect();
    let contacts: Vec<&[Vector3<f64>]> = rows.iter().map(|r| r.2.contacts.as_slice()).collect();
    let normals: Vec<&[Vector3<f64>]> =
        rows.iter().map(|r| r.2.inward_normals.as_slice()).collect();
    let fields = vec![
        Field::new("id", DataType::UInt32, false),
        Field::new("grasp", DataType::UInt32, false),
        Field::new("contacts", points_type(), false),
        Field::new("normals", points_type(), false),
        Field::new("nominal", DataType::Float64, false),
        Field::new("robust", DataType::Float64, false),
        Field::new("zero_samples", DataType::UInt32, false),
    ];
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(rows.iter().map(|r| r.0).collect::<Vec<_>>())),
        Arc::new(UInt32Array::from(rows.iter().map(|r| r.1).collect::<Vec<_>>())),
        points_column(&contacts),
        points_column(&normals),
        Arc::new(Float64Array::from(rows.iter().map(|r| r.2.nominal).collect::<Vec<_>>())),
        Arc::new(Float64Array::from(rows.iter().map(|r| r.2.robust).collect::<Vec<_>>())),
        Arc::new(UInt32Array::from(rows.iter().map(|r| r.2.zero_samples).collect::<Vec<_>>())),
    ];
    RecordBatch::try_new(Arc::new(Schema::new(fields)), columns)
        .expect("consistent columns: this is a bug in pipeline")
}
