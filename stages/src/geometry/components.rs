//! The `components` stage kind: the number of connected pieces of each mesh, counted by shared
//! vertices on the vertices faces reference (trimesh's `body_count`), as `score` (float64) and
//! `components` (uint32), split into `solids` and `voids` (uint32) by the sign of the volume
//! each piece's surface encloses: marching cubes winds the boundary of the occupied region
//! outward, so a solid piece encloses a positive volume and the inner surface of an enclosed void
//! a negative one (`solids + voids = components`). An empty mesh has 0 components.
//!
//! When the optional `voxels` input is connected, every mesh id must have a grid of the same id
//! there, and the voxel components of that grid (occupancy, or density above `level`) are added
//! as `voxel6`, `voxel18` and `voxel26` (uint32) for 6-, 18- and 26-connectivity. They are much
//! cheaper than remeshing; marching cubes at 0.5 follows 18-connectivity except in rare
//! configurations.

use std::collections::HashMap;
use std::sync::Arc;

use arrow::array::{ArrayRef, UInt32Array};
use arrow::datatypes::{DataType, Field};
use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use geometry::components::{mesh_components, solids_and_voids, voxel_components, Connectivity};
use geometry::Grid;
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifacts::voxels::Voxels;
use crate::artifacts::{meshes, scores, MESHES, SCORES, VOXELS};

/// The `components` kind.
pub struct Components;

/// The `with:` block of `components`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ComponentsParams {
    /// For density grids on the optional `voxels` input: a voxel is occupied above this level.
    pub level: f32,
}

impl Default for ComponentsParams {
    fn default() -> Self {
        Self { level: 0.5 }
    }
}

impl StageKind for Components {
    type Params = ComponentsParams;
    const KIND: &'static str = "components";
    // 2: the `solids` and `voids` columns.
    const VERSION: u32 = 2;
    const DOC: &'static str =
        "connected components per mesh (by shared vertices), split into solid pieces and enclosed voids; optionally voxel components with 6/18/26-connectivity";
    const INPUTS: &'static [Port] = &[
        Port::new("meshes", MESHES, "the meshes to count pieces of"),
        Port::optional("voxels", VOXELS, "grids with the same ids, for the voxel6/18/26 columns"),
    ];
    const STREAMED_INPUTS: &'static [&'static str] = &["meshes"];
    const OUTPUTS: &'static [Port] = &[Port::new(
        "scores",
        SCORES,
        "score = components (float64), components, solids, voids (uint32), voxel6/voxel18/voxel26 when voxels are given",
    )];

    fn validate(p: &ComponentsParams) -> Result<(), ParamError> {
        if !p.level.is_finite() {
            return Err(ParamError::new("level", format!("must be finite, got {}", p.level)));
        }
        Ok(())
    }

    fn run(p: &ComponentsParams, ctx: &Context) -> Result<Outputs, StageError> {
        // Meshes row group by row group: memory grows with a row group, not with the table.
        let reader = ctx.table_reader("meshes")?;
        let mut ids = Vec::with_capacity(reader.num_rows());
        let mut counts: Vec<(u32, u32, u32)> = Vec::with_capacity(reader.num_rows());
        for part in reader.parts() {
            let input = meshes::from_table(&part?).map_err(|e| e.at_port("meshes"))?;
            ids.extend(input.iter().map(|(id, _)| *id));
            counts.par_extend(input.par_iter().map(|(_, m)| {
                let (s, v) = solids_and_voids(m);
                (mesh_components(m) as u32, s as u32, v as u32)
            }));
        }
        let column = |name: &str, get: fn(&(u32, u32, u32)) -> u32| -> (Field, ArrayRef) {
            (
                Field::new(name, DataType::UInt32, false),
                Arc::new(UInt32Array::from(counts.iter().map(get).collect::<Vec<_>>())),
            )
        };
        let mut details: Vec<(Field, ArrayRef)> = vec![
            column("components", |c| c.0),
            column("solids", |c| c.1),
            column("voids", |c| c.2),
        ];
        if let Some(t) = ctx.optional_table("voxels")? {
            let grids =
                Voxels::from_table(t).map_err(|e| e.at_port("voxels"))?.into_occupancy(p.level);
            let by_id: HashMap<u32, &Grid<bool>> = grids.iter().map(|(id, g)| (*id, g)).collect();
            let mut matched = Vec::with_capacity(ids.len());
            for (row, id) in ids.iter().enumerate() {
                let grid = by_id.get(id).ok_or_else(|| {
                    StageError::bad_input(
                        "voxels",
                        format!("no grid with id {id} (meshes row {row})"),
                    )
                })?;
                matched.push(*grid);
            }
            for (name, c) in [
                ("voxel6", Connectivity::Six),
                ("voxel18", Connectivity::Eighteen),
                ("voxel26", Connectivity::TwentySix),
            ] {
                let col: Vec<u32> =
                    matched.par_iter().map(|g| voxel_components(g, c) as u32).collect();
                details.push((
                    Field::new(name, DataType::UInt32, false),
                    Arc::new(UInt32Array::from(col)),
                ));
            }
        }
        let score: Vec<f64> = counts.iter().map(|c| f64::from(c.0)).collect();
        let table = scores::to_table(&ids, &score, details);
        Ok(Outputs::from([("scores".to_string(), Artifact::Table(table))]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::AsArray;
    use arrow::datatypes::UInt32Type;
    use arrow::record_batch::RecordBatch;
    use geometry::marching_cubes::marching_cubes;
    use geometry::Mesh;

    fn run(inputs: Vec<(&str, RecordBatch)>) -> Result<RecordBatch, StageError> {
        let registry = crate::registry();
        let stage = registry.get("components").unwrap();
        let resolved = stage.resolve(&serde_json::json!({})).unwrap();
        let ctx = Context::for_test(
            inputs.into_iter().map(|(k, t)| (k.to_string(), Artifact::Table(t))),
            1,
        );
        match stage.run(&resolved, &ctx)?.remove("scores") {
            Some(Artifact::Table(t)) => Ok(t),
            other => panic!("no scores table: {other:?}"),
        }
    }

    fn column(t: &RecordBatch, name: &str) -> Vec<u32> {
        t.column_by_name(name).unwrap().as_primitive::<UInt32Type>().values().to_vec()
    }

    /// Two voxels sharing only a corner: two mesh pieces, 2/2/1 voxel components.
    fn corner_pair() -> Grid<bool> {
        let mut g = Grid::new(4);
        g.set(1, 1, 1, true);
        g.set(2, 2, 2, true);
        g
    }

    fn mesh_of(g: &Grid<bool>) -> Mesh {
        let f = Grid::from_vec(
            g.resolution(),
            g.as_slice().iter().map(|&b| f32::from(u8::from(b))).collect(),
        );
        marching_cubes(&f.unwrap(), 0.5, 1)
    }

    #[test]
    fn counts_mesh_and_voxel_components() {
        let mut edge = Grid::new(4);
        edge.set(1, 1, 1, true);
        edge.set(2, 2, 1, true);
        let meshes = meshes::to_table(&[
            (7, mesh_of(&corner_pair())),
            (9, mesh_of(&edge)),
            (11, Mesh::default()),
        ]);
        let voxels = Voxels::Occupancy {
            resolution: 4,
            grids: vec![(11, Grid::new(4)), (9, edge), (7, corner_pair())],
        };
        let t =
            run(vec![("meshes", meshes.clone()), ("voxels", voxels.to_table().unwrap())]).unwrap();
        assert_eq!(scores::from_table(&t).unwrap(), vec![(7, 2.0), (9, 1.0), (11, 0.0)]);
        assert_eq!(column(&t, "components"), vec![2, 1, 0]);
        assert_eq!(column(&t, "solids"), vec![2, 1, 0]);
        assert_eq!(column(&t, "voids"), vec![0, 0, 0]);
        assert_eq!(column(&t, "voxel6"), vec![2, 2, 0]);
        assert_eq!(column(&t, "voxel18"), vec![2, 1, 0]);
        assert_eq!(column(&t, "voxel26"), vec![1, 1, 0]);
        let plain = run(vec![("meshes", meshes)]).unwrap();
        assert!(plain.column_by_name("voxel18").is_none());
        assert_eq!(column(&plain, "components"), vec![2, 1, 0]);
    }

    #[test]
    fn enclosed_voids_are_counted_apart_from_solid_pieces() {
        // A 5³ block with its 1³ center empty (one void), and a block with a 3³ hollow holding a
        // single voxel (two solids, one void).
        let mut hollow = Grid::new(8);
        let mut nested = Grid::new(9);
        for z in 1..6 {
            for y in 1..6 {
                for x in 1..6 {
                    hollow.set(x, y, z, (x, y, z) != (3, 3, 3));
                }
            }
        }
        for z in 1..8 {
            for y in 1..8 {
                for x in 1..8 {
                    let shell = [x, y, z].iter().any(|&c| c == 1 || c == 7);
                    nested.set(x, y, z, shell || (x, y, z) == (4, 4, 4));
                }
            }
        }
        let t = run(vec![(
            "meshes",
            meshes::to_table(&[(1, mesh_of(&hollow)), (2, mesh_of(&nested))]),
        )])
        .unwrap();
        assert_eq!(column(&t, "components"), vec![2, 3]);
        assert_eq!(column(&t, "solids"), vec![1, 2]);
        assert_eq!(column(&t, "voids"), vec![1, 1]);
    }

    #[test]
    fn missing_voxel_id_and_wrong_schema_are_clear_errors() {
        let meshes = meshes::to_table(&[(7, mesh_of(&corner_pair()))]);
        let voxels = Voxels::Occupancy { resolution: 4, grids: vec![(8, corner_pair())] };
        let err =
            run(vec![("meshes", meshes), ("voxels", voxels.to_table().unwrap())]).unwrap_err();
        assert_eq!(err.to_string(), "input `voxels`: no grid with id 7 (meshes row 0)");
        let as_meshes = Voxels::Occupancy { resolution: 4, grids: vec![(8, corner_pair())] }
            .to_table()
            .unwrap();
        let err = run(vec![("meshes", as_meshes)]).unwrap_err();
        assert!(err.to_string().starts_with("input `meshes`:"), "{err}");
    }
}
