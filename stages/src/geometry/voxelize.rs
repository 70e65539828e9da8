//! The `voxelize` stage kind: meshes to occupancy grids (normalize into the grid, exact
//! triangle/box surface voxels, interior fill; see `geometry::voxelize`), with optional random
//! rotations for augmentation.
//!
//! Without rotations, grid ids are the mesh ids. With `rotations: R > 0` every mesh gives `R + 1`
//! grids: the mesh as it is and `R` uniformly random rotations of it (each normalized after
//! rotating), with ids `mesh_id·(R + 1) + r`, r = 0 for the unrotated one. Rotation r of mesh
//! `id` depends only on (seed, id, r).

use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use geometry::voxelize::{rotate, seeded_rotation, voxelize, VoxelizeConfig};
use geometry::Grid;
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifacts::voxels::Voxels;
use crate::artifacts::{meshes, MESHES, VOXELS};

/// The `voxelize` kind.
pub struct Voxelize;

/// The `with:` block of `voxelize`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct VoxelizeParams {
    /// Grid resolution n (a power of two, 8 to 256).
    pub resolution: u32,
    /// Empty voxels on each side of the longest bounding-box side: the mesh's longest side spans
    /// n − 2·margin voxels.
    pub margin: u32,
    /// Random rotations per mesh, added to the unrotated grid (0: none).
    pub rotations: u32,
}

impl Default for VoxelizeParams {
    fn default() -> Self {
        Self { resolution: 32, margin: 1, rotations: 0 }
    }
}

impl StageKind for Voxelize {
    type Params = VoxelizeParams;
    const KIND: &'static str = "voxelize";
    const VERSION: u32 = 1;
    const DOC: &'static str =
        "meshes to occupancy grids: normalize into the grid, surface voxels by exact triangle/box overlap, interior fill, optional random rotations";
    const INPUTS: &'static [Port] = &[Port::new("meshes", MESHES, "the meshes to voxelize")];
    const OUTPUTS: &'static [Port] = &[Port::new(
        "voxels",
        VOXELS,
        "one occupancy grid per mesh (and rotation: id = mesh_id·(rotations + 1) + r)",
    )];

    fn validate(p: &VoxelizeParams) -> Result<(), ParamError> {
        if !p.resolution.is_power_of_two() || !(8..=256).contains(&p.resolution) {
            return Err(ParamError::new(
                "resolution",
                format!("must be a power of two from 8 to 256, got {}", p.resolution),
            ));
        }
        if 2 * p.margin >= p.resolution {
            return Err(ParamError::new(
                "margin",
                format!("must be below resolution / 2, got {}", p.margin),
            ));
        }
        if p.rotations > 1023 {
            return Err(ParamError::new(
                "rotations",
                format!("must be at most 1023, got {}", p.rotations),
            ));
        }
        Ok(())
    }

    fn run(p: &VoxelizeParams, ctx: &Context) -> Result<Outputs, StageError> {
        let input = meshes::from_table(ctx.table("meshes")?).map_err(|e| e.at_port("meshes"))?;
        let config =
            VoxelizeConfig { resolution: p.resolution as usize, margin: p.margin as usize };
        let copies = p.rotations as u64 + 1;
        if let Some((id, _)) =
            input.iter().find(|(id, _)| (*id as u64 + 1) * copies > u32::MAX as u64 + 1)
        {
            return Err(StageError::bad_input(
                "meshes",
                format!("id {id} times {copies} rotations does not fit a uint32 id"),
            ));
        }
        ctx.progress().set_total(input.len() as u64 * copies);
        let seed = ctx.seed();
        let jobs: Vec<(usize, u32)> =
            (0..input.len()).flat_map(|i| (0..=p.rotations).map(move |r| (i, r))).collect();
        let grids: Vec<(u32, Grid<bool>)> = jobs
            .par_iter()
            .map(|&(i, r)| {
                let (id, mesh) = &input[i];
                let grid = if r == 0 {
                    voxelize(mesh, &config)
                } else {
                    voxelize(&rotate(mesh, &seeded_rotation(seed, *id, r)), &config)
                };
                ctx.progress().advance(1);
                ((*id as u64 * copies + r as u64) as u32, grid)
            })
            .collect();
        let table = Voxels::Occupancy { resolution: config.resolution, grids }
            .to_table()
            .map_err(StageError::other)?;
        Ok(Outputs::from([("voxels".to_string(), Artifact::Table(table))]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::Mesh;

    fn tetrahedron() -> Mesh {
        Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        }
    }

    fn run(
        table: arrow::record_batch::RecordBatch,
        params: serde_json::Value,
    ) -> Result<Voxels, StageError> {
        let registry = crate::registry();
        let stage = registry.get("voxelize").unwrap();
        let resolved = stage.resolve(&params).unwrap();
        let ctx = Context::for_test([("meshes".to_string(), Artifact::Table(table))], 3);
        let out = stage.run(&resolved, &ctx)?;
        match &out["voxels"] {
            Artifact::Table(t) => Ok(Voxels::from_table(t).unwrap()),
            other => panic!("not a table: {other:?}"),
        }
    }

    #[test]
    fn rotations_multiply_ids_and_are_thread_independent() {
        let table = meshes::to_table(&[(0, tetrahedron()), (5, tetrahedron())]);
        let params = serde_json::json!({ "resolution": 16, "rotations": 2 });
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        let one = pool(1).install(|| run(table.clone(), params.clone()).unwrap());
        let two = pool(2).install(|| run(table.clone(), params.clone()).unwrap());
        assert_eq!(one, two);
        assert_eq!(one.ids(), vec![0, 1, 2, 15, 16, 17]);
        let grids = one.into_occupancy(0.5);
        assert_eq!(grids[0].1, grids[3].1, "unrotated copies of the same mesh differ");
        assert_ne!(grids[1].1, grids[2].1, "two rotations gave the same grid");
        assert_ne!(grids[1].1, grids[4].1, "rotations do not depend on the mesh id");
    }

    #[test]
    fn bad_meshes_table_names_the_row() {
        let mut bad = tetrahedron();
        bad.faces[2] = [0, 3, 9];
        let err = run(meshes::to_table(&[(0, tetrahedron()), (1, bad)]), serde_json::json!({}))
            .unwrap_err();
        assert!(err.to_string().starts_with("input `meshes`: row 1 (id 1): face 2"), "{err}");
    }

    #[test]
    fn margin_must_leave_room() {
        let registry = crate::registry();
        let stage = registry.get("voxelize").unwrap();
        let err = stage.resolve(&serde_json::json!({ "resolution": 8, "margin": 4 })).unwrap_err();
        assert_eq!(err.path, "margin");
        assert_eq!(
            stage.resolve(&serde_json::json!({ "resolution": 12 })).unwrap_err().path,
            "resolution"
        );
    }
}
