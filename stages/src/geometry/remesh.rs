//! The `remesh` stage kind: voxels to meshes by Lewiner-topology marching cubes at `level` with
//! `pad` layers of zeros, then `smoothing_iterations` passes of trimesh-style Laplacian
//! smoothing (see `geometry::remesh`). Occupancy grids are read as 0/1, densities as they are.
//! Parallel over objects; an object whose grid has no crossing gives an empty mesh (a row with
//! no vertices and no faces), not an error. Vertex coordinates are in voxel units of the input
//! grid (voxel centers at integers).

use arrow::record_batch::RecordBatch;
use engine::{Context, Outputs, ParamError, Port, StageError, StageKind};
use geometry::remesh::{remesh, RemeshParams};
use geometry::smoothing::LaplacianParams;
use geometry::Mesh;
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifacts::voxels::{VoxelsError, VoxelsView};
use crate::artifacts::{meshes, MESHES, VOXELS};

/// The `remesh` kind.
pub struct Remesh;

/// The `with:` block of `remesh`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RemeshStageParams {
    /// Iso level: a corner is inside when its value exceeds it.
    pub level: f32,
    /// Layers of zeros added around the grid so that surfaces close (0 to 8).
    pub pad: u32,
    /// Laplacian smoothing passes after marching cubes (0: none).
    pub smoothing_iterations: u32,
    /// Smoothing diffusion speed λ, in (0, 1].
    pub lamb: f32,
    /// Restore the volume after every smoothing pass by scaling about the center of mass.
    pub volume_constraint: bool,
}

impl Default for RemeshStageParams {
    fn default() -> Self {
        Self { level: 0.5, pad: 1, smoothing_iterations: 3, lamb: 0.5, volume_constraint: true }
    }
}

impl RemeshStageParams {
    /// The library parameters these stand for.
    pub fn to_remesh(&self) -> RemeshParams {
        RemeshParams {
            level: self.level,
            pad: self.pad as usize,
            smoothing: LaplacianParams {
                iterations: self.smoothing_iterations as usize,
                lamb: self.lamb,
                volume_constraint: self.volume_constraint,
            },
        }
    }
}

impl StageKind for Remesh {
    type Params = RemeshStageParams;
    const KIND: &'static str = "remesh";
    const VERSION: u32 = 1;
    const DOC: &'static str =
        "voxels to meshes: Lewiner marching cubes (scikit-image topology, outward winding) then Laplacian smoothing";
    const INPUTS: &'static [Port] =
        &[Port::new("voxels", VOXELS, "occupancy or density grids to turn into surfaces")];
    const OUTPUTS: &'static [Port] =
        &[Port::new("meshes", MESHES, "one mesh per grid, same ids, in voxel units")];
    const STREAMED_INPUTS: &'static [&'static str] = &["voxels"];

    fn validate(p: &RemeshStageParams) -> Result<(), ParamError> {
        if !p.level.is_finite() {
            return Err(ParamError::new("level", format!("must be finite, got {}", p.level)));
        }
        if p.pad > 8 {
            return Err(ParamError::new("pad", format!("must be at most 8, got {}", p.pad)));
        }
        if !(p.lamb > 0.0 && p.lamb <= 1.0) {
            return Err(ParamError::new("lamb", format!("must be in (0, 1], got {}", p.lamb)));
        }
        if p.smoothing_iterations > 1000 {
            return Err(ParamError::new(
                "smoothing_iterations",
                format!("must be at most 1000, got {}", p.smoothing_iterations),
            ));
        }
        Ok(())
    }

    fn run(p: &RemeshStageParams, ctx: &Context) -> Result<Outputs, StageError> {
        // Row group by row group, a few objects at a time: memory grows with a row group of
        // grids and a chunk of meshes, not with the table. The meshes go out in input order,
        // so the bytes are those of the whole table encoded at once, for any thread count.
        let reader = ctx.table_reader("voxels")?;
        let schema_only = RecordBatch::new_empty(reader.schema());
        VoxelsView::new(&schema_only).map_err(|e| e.at_port("voxels"))?;
        ctx.progress().set_total(reader.num_rows() as u64);
        let params = p.to_remesh();
        let mut out = ctx.table_writer("meshes", MESHES, meshes::schema(false))?;
        for part in reader.parts() {
            let part = part?;
            let view = VoxelsView::new(&part).map_err(|e| e.at_port("voxels"))?;
            let rows: Vec<usize> = (0..view.len()).collect();
            for chunk in rows.chunks(CHUNK) {
                let meshes: Vec<(u32, Mesh)> = chunk
                    .par_iter()
                    .map(|&row| {
                        let mesh = remesh(&view.density(row)?, &params);
                        ctx.progress().advance(1);
                        Ok((view.id(row), mesh))
                    })
                    .collect::<Result<_, VoxelsError>>()
                    .map_err(|e| e.at_port("voxels"))?;
                out.write(&meshes::to_table(&meshes))?;
            }
        }
        out.finish()?;
        Ok(Outputs::new())
    }
}

/// Objects remeshed between two writes of meshes.
const CHUNK: usize = 64;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::artifacts::voxels::Voxels;
    use engine::Artifact;
    use geometry::Grid;

    fn run(
        table: arrow::record_batch::RecordBatch,
        params: serde_json::Value,
    ) -> Result<Vec<(u32, Mesh)>, StageError> {
        let registry = crate::registry();
        let stage = registry.get("remesh").unwrap();
        let resolved = stage.resolve(&params).unwrap();
        let ctx = Context::for_test([("voxels".to_string(), Artifact::Table(table))], 1);
        let out = stage.run(&resolved, &ctx)?;
        assert!(out.is_empty(), "meshes are written, not returned");
        let bytes = ctx.take_written("meshes").expect("meshes written");
        let (table, _) = engine::artifact::parquet_to_table(bytes).unwrap();
        Ok(meshes::from_table(&table).unwrap())
    }

    fn speckle(n: usize, seed: u64) -> Grid<bool> {
        let mut g = Grid::new(n);
        let mut s = seed;
        for v in g.as_mut_slice() {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            *v = (s >> 33).is_multiple_of(4);
        }
        g
    }

    #[test]
    fn occupancy_and_density_tables_give_the_same_meshes() {
        let grids: Vec<(u32, Grid<bool>)> =
            (0..4).map(|i| (10 + i, speckle(8, i as u64))).collect();
        let occ = Voxels::Occupancy { resolution: 8, grids: grids.clone() };
        let dens = Voxels::Density { resolution: 8, grids: occ.clone().into_density() };
        let a = run(occ.to_table().unwrap(), serde_json::json!({})).unwrap();
        let b = run(dens.to_table().unwrap(), serde_json::json!({})).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.iter().map(|(id, _)| *id).collect::<Vec<_>>(), vec![10, 11, 12, 13]);
        // Without smoothing the stage is plain marching cubes.
        let raw =
            run(occ.to_table().unwrap(), serde_json::json!({ "smoothing_iterations": 0 })).unwrap();
        let direct = geometry::marching_cubes::marching_cubes(&occ.into_density()[0].1, 0.5, 1);
        assert_eq!(raw[0].1, direct);
        assert_ne!(raw[0].1.vertices, a[0].1.vertices, "smoothing moved nothing");
    }

    #[test]
    fn same_meshes_with_one_or_two_threads() {
        let grids: Vec<(u32, Grid<bool>)> =
            (0..6).map(|i| (i, speckle(10, 100 + i as u64))).collect();
        let table = Voxels::Occupancy { resolution: 10, grids }.to_table().unwrap();
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        let one = pool(1).install(|| run(table.clone(), serde_json::json!({})).unwrap());
        let two = pool(2).install(|| run(table.clone(), serde_json::json!({})).unwrap());
        assert_eq!(one, two);
    }

    #[test]
    fn streamed_row_groups_give_the_bytes_of_the_whole_table() {
        use engine::artifact::{table_to_parquet, TableFile};
        // 150 sparse 32³ density grids: two row groups of voxels in, two or more of meshes out.
        let grids: Vec<(u32, Grid<f32>)> = (0..150)
            .map(|i| {
                let mut g = Grid::new(32);
                let mut s = 1000 + i as u64;
                for v in g.as_mut_slice() {
                    s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    *v = if (s >> 33).is_multiple_of(32) { 1.0 } else { 0.0 };
                }
                (i, g)
            })
            .collect();
        let voxels = Voxels::Density { resolution: 32, grids: grids.clone() };
        let stored = table_to_parquet(&voxels.to_table().unwrap(), &VOXELS).unwrap();
        assert_eq!(TableFile::from_bytes(stored.clone()).unwrap().num_row_groups(), 2);
        let params = RemeshStageParams::default().to_remesh();
        let all: Vec<(u32, Mesh)> = grids.iter().map(|(id, g)| (*id, remesh(g, &params))).collect();
        let whole = table_to_parquet(&meshes::to_table(&all), &MESHES).unwrap();
        assert!(TableFile::from_bytes(whole.clone()).unwrap().num_row_groups() >= 2);
        let registry = crate::registry();
        let stage = registry.get("remesh").unwrap();
        let resolved = stage.resolve(&serde_json::json!({})).unwrap();
        let streamed = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let file = TableFile::from_bytes(stored.clone()).unwrap();
                let none: Vec<(String, Artifact)> = Vec::new();
                let ctx = Context::for_test(none, 1).with_stored_table("voxels", file);
                stage.run(&resolved, &ctx).unwrap();
                ctx.take_written("meshes").unwrap()
            })
        };
        assert!(streamed(1) == whole, "one thread");
        assert!(streamed(2) == whole, "two threads");
    }

    #[test]
    fn empty_grids_give_empty_meshes() {
        let table =
            Voxels::Occupancy { resolution: 8, grids: vec![(3, Grid::new(8))] }.to_table().unwrap();
        let out = run(table, serde_json::json!({})).unwrap();
        assert_eq!(out, vec![(3, Mesh::default())]);
        let none = Voxels::Density { resolution: 8, grids: vec![] }.to_table().unwrap();
        assert!(run(none, serde_json::json!({})).unwrap().is_empty());
    }

    #[test]
    fn wrong_schema_is_a_clear_error() {
        let table = meshes::to_table(&[(0, Mesh::default())]);
        let err = run(table, serde_json::json!({})).unwrap_err();
        assert!(err.to_string().starts_with("input `voxels`:"), "{err}");
    }

    #[test]
    fn parameters_are_range_checked() {
        let registry = crate::registry();
        let stage = registry.get("remesh").unwrap();
        assert_eq!(stage.resolve(&serde_json::json!({ "lamb": 1.5 })).unwrap_err().path, "lamb");
        assert_eq!(stage.resolve(&serde_json::json!({ "pad": 9 })).unwrap_err().path, "pad");
        let defaults = stage.resolve(&serde_json::json!({})).unwrap();
        assert_eq!(defaults["smoothing_iterations"], 3);
        assert_eq!(defaults["volume_constraint"], true);
    }
}
