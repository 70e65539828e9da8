//! The `thin_objects` stage kind: appends a few deliberately thin objects to a voxels artifact,
//! as the paper left three thin KIT models in its components experiment ("very thin examples
//! that resulted in voxelized versions with detached components and holes", section 4.2).
//!
//! Our voxelizer fills every KIT model into one solid piece, so the bad data is made here:
//! surfaces thinner than a voxel (a spherical shell, a tube, a disk, all tilted against the grid)
//! sampled at the voxel centers, which leaves holes and detached fragments. Object `k` cycles
//! through the three shapes, each a little rotated from the last; nothing is random.

use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use geometry::Grid;
use nalgebra::Vector3;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifacts::voxels::Voxels;
use crate::artifacts::VOXELS;

/// The `thin_objects` kind.
pub struct ThinObjects;

/// The `with:` block of `thin_objects`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ThinObjectsParams {
    /// Thin objects to append (the paper kept 3; 0 passes the input through unchanged).
    pub count: u32,
    /// Wall thickness in voxels; below about 1 the walls break up into pieces.
    pub thickness: f64,
}

impl Default for ThinObjectsParams {
    fn default() -> Self {
        Self { count: 3, thickness: 0.4 }
    }
}

/// Thin object `k` at resolution `n`.
pub fn thin_object(n: usize, k: u32, thickness: f64) -> Grid<bool> {
    let c = (n as f64 - 1.0) / 2.0;
    let half = thickness / 2.0;
    let nf = n as f64;
    let turn = 0.13 * f64::from(k / 3);
    let axis = Vector3::new(1.0, 0.37 + turn, 0.21).normalize();
    let normal = Vector3::new(0.31, 0.77 + turn, 1.0).normalize();
    let mut bits = vec![false; n * n * n];
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                let p = Vector3::new(x as f64 - c, y as f64 - c, z as f64 - c);
                let r2 = p.norm_squared();
                let inside = match k % 3 {
                    // A spherical shell.
                    0 => (r2.sqrt() - 0.38 * nf).abs() < half,
                    // A tube around a tilted axis.
                    1 => {
                        let along = p.dot(&axis);
                        let radial = (r2 - along * along).max(0.0).sqrt();
                        (radial - 0.3 * nf).abs() < half && along.abs() < 0.4 * nf
                    }
                    // A tilted disk.
                    _ => {
                        let height = p.dot(&normal);
                        height.abs() < half && (r2 - height * height) < (0.42 * nf).powi(2)
                    }
                };
                bits[x + n * (y + n * z)] = inside;
            }
        }
    }
    Grid::from_vec(n, bits).expect("n³ values: this is a bug in pipeline")
}

impl StageKind for ThinObjects {
    type Params = ThinObjectsParams;
    const KIND: &'static str = "thin_objects";
    const VERSION: u32 = 1;
    const DOC: &'static str =
        "append a few thin, fragmented objects (shell, tube, disk thinner than a voxel) to occupancy voxels, as the paper left three thin models in";
    const INPUTS: &'static [Port] = &[Port::new("voxels", VOXELS, "occupancy grids")];
    const OUTPUTS: &'static [Port] = &[Port::new(
        "voxels",
        VOXELS,
        "the input's objects, then the thin ones with ids after the largest input id",
    )];

    fn validate(p: &ThinObjectsParams) -> Result<(), ParamError> {
        if !(p.thickness.is_finite() && p.thickness > 0.0 && p.thickness <= 4.0) {
            return Err(ParamError::new(
                "thickness",
                format!("must be in (0, 4] voxels, got {}", p.thickness),
            ));
        }
        if p.count > 1000 {
            return Err(ParamError::new("count", format!("at most 1000, got {}", p.count)));
        }
        Ok(())
    }

    fn run(p: &ThinObjectsParams, ctx: &Context) -> Result<Outputs, StageError> {
        let input = Voxels::from_table(ctx.table("voxels")?).map_err(|e| e.at_port("voxels"))?;
        let Voxels::Occupancy { resolution, mut grids } = input else {
            return Err(StageError::bad_input(
                "voxels",
                "thin_objects appends to occupancy grids, not densities",
            ));
        };
        let next = grids.iter().map(|(id, _)| id + 1).max().unwrap_or(0);
        for k in 0..p.count {
            grids.push((next + k, thin_object(resolution, k, p.thickness)));
        }
        let table =
            Voxels::Occupancy { resolution, grids }.to_table().map_err(StageError::other)?;
        Ok(Outputs::from([("voxels".to_string(), Artifact::Table(table))]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::components::{voxel_components, Connectivity};

    #[test]
    fn thin_objects_come_out_in_pieces_and_thick_ones_whole() {
        // Remeshed pieces at the default thickness (what the `components` quality counts), the
        // same as scikit-image's marching cubes + trimesh's body_count give on these grids.
        let want = [7, 23, 26, 7, 22, 9];
        for (k, want) in (0..6).zip(want) {
            let grid = thin_object(32, k, ThinObjectsParams::default().thickness);
            let density = Grid::from_vec(
                32,
                grid.as_slice().iter().map(|&b| f32::from(u8::from(b))).collect(),
            )
            .unwrap();
            let mesh = geometry::marching_cubes::marching_cubes(&density, 0.5, 1);
            assert_eq!(geometry::components::mesh_components(&mesh), want, "object {k}");
            // With walls two voxels thick the same surfaces are one solid piece.
            let thick = thin_object(32, k, 2.0);
            assert_eq!(voxel_components(&thick, Connectivity::TwentySix), 1, "object {k}");
        }
    }

    #[test]
    fn appends_after_the_largest_id_and_passes_through_with_count_zero() {
        let one = Grid::from_vec(8, vec![true; 512]).unwrap();
        let input = Voxels::Occupancy { resolution: 8, grids: vec![(4, one.clone()), (9, one)] };
        let run = |count| {
            let ctx = Context::for_test(
                [("voxels".to_string(), Artifact::Table(input.to_table().unwrap()))],
                1,
            );
            let out =
                ThinObjects::run(&ThinObjectsParams { count, ..Default::default() }, &ctx).unwrap();
            match &out["voxels"] {
                Artifact::Table(t) => Voxels::from_table(t).unwrap(),
                Artifact::File(_) => panic!("a table"),
            }
        };
        assert_eq!(run(2).ids(), [4, 9, 10, 11]);
        assert_eq!(run(0), input);
        let bad = ThinObjectsParams { thickness: 0.0, ..Default::default() };
        assert_eq!(ThinObjects::validate(&bad).unwrap_err().path, "thickness");
    }
}
