//! The black-box quality functions of `pg_finetune`, selected and configured by its `quality`
//! block (`{ kind: occupancy, threshold: 0.5 }`). Each scores one generated density grid; the
//! finetune calls them in parallel over the batch. Every function is deterministic in (grid,
//! seed, object id).
//!
//! - `occupancy`: the fraction of voxels whose density exceeds `threshold` (cheap; for tests and
//!   quick pipelines).
//! - `components`: the number of connected pieces of the remeshed surface (`remesh` then
//!   `components`, the same code as those stage kinds); `count: solids` or `count: voids` counts
//!   only the pieces whose surface encloses a positive volume (solid pieces) or a negative one
//!   (the inner surfaces of enclosed voids), as the `components` stage's `solids` and `voids`
//!   columns do.
//! - `grasp`: the mean robust grasp quality of the remeshed surface (`remesh` then
//!   `grasp_quality`), with the stage seed and the object id keying its grasp sampling.
//!
//! The `remesh` and `grasp` sub-blocks take the parameters of the `remesh` and `grasp_quality`
//! kinds, with the same defaults: `{ kind: grasp, remesh: { smoothing_iterations: 3 }, grasp:
//! { grasps: 10 } }`. The finetune's `grasp.grasps` is its own: it can score each generated
//! object with more grasps than the evaluation's `grasp_quality` stage uses, which lowers the
//! quality's sampling noise (its spread over the grasp sampling falls about as 1/√grasps) at a
//! proportional cost.

use geometry::components::{mesh_components, solids_and_voids};
use geometry::remesh::remesh;
use geometry::Grid;
use grasp::{evaluate_object, GraspParams};

use crate::geometry::remesh::RemeshStageParams;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The `quality` block of `pg_finetune`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Quality {
    /// The occupied fraction of the grid.
    Occupancy {
        /// A voxel is occupied when its density exceeds this.
        #[serde(default = "half")]
        threshold: f32,
    },
    /// Connected pieces of the remeshed surface.
    Components {
        /// The parameters of `remesh`.
        #[serde(default)]
        remesh: RemeshStageParams,
        /// `all` pieces, only `solids` (surfaces enclosing a positive volume) or only `voids`
        /// (inner surfaces of enclosed voids, wound inward).
        #[serde(default)]
        count: ComponentCount,
    },
    /// The mean robust grasp quality of the remeshed surface.
    Grasp {
        /// The parameters of `remesh`.
        #[serde(default)]
        remesh: RemeshStageParams,
        /// The parameters of `grasp_quality`.
        #[serde(default)]
        grasp: GraspParams,
    },
}

/// Which components the `components` quality counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ComponentCount {
    /// Every connected piece of the surface (trimesh's `body_count`).
    #[default]
    All,
    /// Pieces whose surface encloses a positive volume.
    Solids,
    /// Inner surfaces of enclosed voids.
    Voids,
}

fn half() -> f32 {
    0.5
}

impl Default for Quality {
    fn default() -> Self {
        Quality::Occupancy { threshold: half() }
    }
}

impl Quality {
    /// The quality of `grid`; `seed` and `object_id` key any randomness of the function.
    pub fn evaluate(&self, grid: &Grid<f32>, seed: u64, object_id: u32) -> f64 {
        match self {
            Quality::Occupancy { threshold } => {
                let v = grid.as_slice();
                v.iter().filter(|&&d| d > *threshold).count() as f64 / v.len().max(1) as f64
            }
            Quality::Components { remesh: r, count } => {
                let mesh = remesh(grid, &r.to_remesh());
                match count {
                    ComponentCount::All => mesh_components(&mesh) as f64,
                    ComponentCount::Solids => solids_and_voids(&mesh).0 as f64,
                    ComponentCount::Voids => solids_and_voids(&mesh).1 as f64,
                }
            }
            Quality::Grasp { remesh: r, grasp } => {
                evaluate_object(&remesh(grid, &r.to_remesh()), grasp, seed, object_id).score
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn occupancy_counts_voxels_above_threshold() {
        let g = Grid::from_vec(2, vec![0.1, 0.6, 0.9, 0.5, 0.0, 1.0, 0.2, 0.51]).unwrap();
        assert_eq!(Quality::default().evaluate(&g, 0, 0), 4.0 / 8.0);
        assert_eq!(Quality::Occupancy { threshold: 0.05 }.evaluate(&g, 0, 0), 7.0 / 8.0);
    }

    #[test]
    fn parses_tagged_blocks() {
        let q: Quality =
            serde_json::from_value(serde_json::json!({ "kind": "occupancy" })).unwrap();
        assert_eq!(q, Quality::default());
        let bad = serde_json::from_value::<Quality>(
            serde_json::json!({ "kind": "occupancy", "thresh": 1 }),
        );
        assert!(bad.is_err());
        assert!(serde_json::from_value::<Quality>(serde_json::json!({ "kind": "nope" })).is_err());
        let q: Quality = serde_json::from_value(serde_json::json!({ "kind": "grasp" })).unwrap();
        assert_eq!(
            q,
            Quality::Grasp { remesh: RemeshStageParams::default(), grasp: GraspParams::default() }
        );
    }

    /// Two separate solid boxes in a 12³ grid.
    fn two_boxes() -> Grid<f32> {
        let n = 12;
        let mut g = Grid::new(n);
        for z in 2..6 {
            for y in 2..6 {
                for x in 2..6 {
                    g.set(x, y, z, 1.0);
                    g.set(x + 5, y + 5, z + 5, 1.0);
                }
            }
        }
        g
    }

    #[test]
    fn components_count_the_remeshed_pieces() {
        let q: Quality =
            serde_json::from_value(serde_json::json!({ "kind": "components" })).unwrap();
        assert_eq!(q.evaluate(&two_boxes(), 0, 0), 2.0);
        assert_eq!(q.evaluate(&Grid::new(8), 0, 0), 0.0);
        // Hollow out the first box's 2³ core: one more component, a void.
        let mut hollow = two_boxes();
        for z in 3..5 {
            for y in 3..5 {
                for x in 3..5 {
                    hollow.set(x, y, z, 0.0);
                }
            }
        }
        let with = |count: &str| -> f64 {
            let q: Quality =
                serde_json::from_value(serde_json::json!({ "kind": "components", "count": count }))
                    .unwrap();
            q.evaluate(&hollow, 0, 0)
        };
        assert_eq!((with("all"), with("solids"), with("voids")), (3.0, 2.0, 1.0));
    }

    /// A grasp quality from more grasps per object varies less over the grasp sampling (the
    /// object id keys it), which is what `grasp.grasps` in the finetune's quality buys.
    #[test]
    fn more_grasps_per_object_lower_the_sampling_spread() {
        let mut g = Grid::new(12);
        for z in 3..9 {
            for y in 4..8 {
                for x in 2..10 {
                    g.set(x, y, z, 1.0);
                }
            }
        }
        let spread = |grasps: u32| -> f64 {
            let q: Quality = serde_json::from_value(
                serde_json::json!({ "kind": "grasp", "grasp": { "grasps": grasps } }),
            )
            .unwrap();
            let v: Vec<f64> = (0..12).map(|id| q.evaluate(&g, 5, id)).collect();
            let m = v.iter().sum::<f64>() / v.len() as f64;
            (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
        };
        let (few, many) = (spread(2), spread(32));
        assert!(few > 0.0, "the grasp sampling must vary with the object id");
        assert!(many < 0.6 * few, "2 grasps: spread {few}; 32 grasps: {many}");
    }

    #[test]
    fn grasp_quality_is_deterministic_and_in_range() {
        let q: Quality = serde_json::from_value(
            serde_json::json!({ "kind": "grasp", "grasp": { "grasps": 5 } }),
        )
        .unwrap();
        let mut g = Grid::new(12);
        for z in 3..9 {
            for y in 4..8 {
                for x in 2..10 {
                    g.set(x, y, z, 1.0);
                }
            }
        }
        let a = q.evaluate(&g, 3, 1);
        assert_eq!(a, q.evaluate(&g, 3, 1));
        assert!(a.is_finite() && a >= 0.0, "{a}");
    }
}
