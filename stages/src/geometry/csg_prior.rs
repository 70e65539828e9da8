//! The `csg_prior` stage kind: the paper's synthetic prior, objects of a few cylinders merged by
//! constructive solid geometry, as a voxels artifact (see `geometry::csg` for the recipe).

use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use geometry::csg::{CsgConfig, CsgOp};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifacts::voxels::Voxels;
use crate::artifacts::VOXELS;

/// The `csg_prior` kind.
pub struct CsgPrior;

/// A CSG operation merging the next cylinder into the solid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Op {
    Union,
    Difference,
    Intersection,
}

/// The `with:` block of `csg_prior`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct CsgPriorParams {
    /// Number of objects; ids are 0..count.
    pub count: u32,
    /// Grid resolution n (a power of two, 8 to 256).
    pub resolution: u32,
    /// Cylinders per object.
    pub cylinders: u32,
    /// Operations drawn uniformly for the second and later cylinders (`union`, `difference`,
    /// `intersection`); a draw that would empty the solid is redrawn.
    pub ops: Vec<Op>,
    /// Cylinder radius range [min, max], as fractions of the resolution.
    pub radius: [f32; 2],
    /// Cylinder length range [min, max] (cap to cap), as fractions of the resolution. A cylinder
    /// that cannot fit the grid with one empty voxel layer around is scaled down.
    pub length: [f32; 2],
}

impl Default for CsgPriorParams {
    fn default() -> Self {
        let c = CsgConfig::default();
        Self {
            count: 8192,
            resolution: c.resolution as u32,
            cylinders: c.cylinders as u32,
            ops: vec![Op::Union],
            radius: c.radius,
            length: c.length,
        }
    }
}

impl CsgPriorParams {
    fn config(&self) -> CsgConfig {
        CsgConfig {
            resolution: self.resolution as usize,
            cylinders: self.cylinders as usize,
            ops: self
                .ops
                .iter()
                .map(|op| match op {
                    Op::Union => CsgOp::Union,
                    Op::Difference => CsgOp::Difference,
                    Op::Intersection => CsgOp::Intersection,
                })
                .collect(),
            radius: self.radius,
            length: self.length,
        }
    }
}

fn check_range(path: &str, range: [f32; 2], max: f32) -> Result<(), ParamError> {
    let [lo, hi] = range;
    if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi && hi <= max) {
        return Err(ParamError::new(
            path,
            format!("must be [min, max] with 0 < min ≤ max ≤ {max}, got [{lo}, {hi}]"),
        ));
    }
    Ok(())
}

impl StageKind for CsgPrior {
    type Params = CsgPriorParams;
    const KIND: &'static str = "csg_prior";
    const VERSION: u32 = 1;
    const DOC: &'static str =
        "random merges of cylinders by constructive solid geometry on a voxel grid (the paper's synthetic prior)";
    const INPUTS: &'static [Port] = &[];
    const OUTPUTS: &'static [Port] =
        &[Port::new("voxels", VOXELS, "one occupancy grid per object, ids 0..count")];

    fn validate(p: &CsgPriorParams) -> Result<(), ParamError> {
        if !p.resolution.is_power_of_two() || !(8..=256).contains(&p.resolution) {
            return Err(ParamError::new(
                "resolution",
                format!("must be a power of two from 8 to 256, got {}", p.resolution),
            ));
        }
        if p.count == 0 {
            return Err(ParamError::new("count", "must be at least 1"));
        }
        if p.cylinders == 0 || p.cylinders > 64 {
            return Err(ParamError::new(
                "cylinders",
                format!("must be 1 to 64, got {}", p.cylinders),
            ));
        }
        if p.ops.is_empty() {
            return Err(ParamError::new(
                "ops",
                "must list at least one of union, difference, intersection",
            ));
        }
        check_range("radius", p.radius, 0.5)?;
        check_range("length", p.length, 1.0)
    }

    fn run(p: &CsgPriorParams, ctx: &Context) -> Result<Outputs, StageError> {
        let config = p.config();
        let ids: Vec<u32> = (0..p.count).collect();
        ctx.progress().set_total(p.count as u64);
        let mut grids = Vec::with_capacity(ids.len());
        // Chunks keep progress moving; each object depends only on (seed, id).
        for chunk in ids.chunks(1024) {
            let made = geometry::csg::objects(&config, ctx.seed(), chunk);
            grids.extend(chunk.iter().copied().zip(made));
            ctx.progress().advance(chunk.len() as u64);
        }
        let voxels = Voxels::Occupancy { resolution: config.resolution, grids };
        let table = voxels.to_table().map_err(StageError::other)?;
        Ok(Outputs::from([("voxels".to_string(), Artifact::Table(table))]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(params: serde_json::Value, seed: u64) -> Voxels {
        let registry = crate::registry();
        let stage = registry.get("csg_prior").unwrap();
        let resolved = stage.resolve(&params).unwrap();
        let out = stage.run(&resolved, &Context::for_test([], seed)).unwrap();
        match &out["voxels"] {
            Artifact::Table(t) => Voxels::from_table(t).unwrap(),
            other => panic!("not a table: {other:?}"),
        }
    }

    #[test]
    fn makes_count_objects_at_the_resolution() {
        let v = run(serde_json::json!({ "count": 5, "resolution": 16 }), 1);
        assert_eq!(v.resolution(), 16);
        assert_eq!(v.ids(), vec![0, 1, 2, 3, 4]);
    }

    #[test]
    fn identical_with_one_or_two_threads() {
        let params = serde_json::json!({ "count": 40, "ops": ["union", "difference"] });
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        let one = pool(1).install(|| run(params.clone(), 7).to_table().unwrap());
        let two = pool(2).install(|| run(params.clone(), 7).to_table().unwrap());
        assert_eq!(one, two);
        assert_ne!(one, run(params, 8).to_table().unwrap());
    }

    #[test]
    fn bad_parameters_are_refused_with_their_path() {
        let registry = crate::registry();
        let stage = registry.get("csg_prior").unwrap();
        let path = |v: serde_json::Value| stage.resolve(&v).unwrap_err().path;
        assert_eq!(path(serde_json::json!({ "resolution": 30 })), "resolution");
        assert_eq!(path(serde_json::json!({ "count": 0 })), "count");
        assert_eq!(path(serde_json::json!({ "ops": [] })), "ops");
        assert_eq!(path(serde_json::json!({ "radius": [0.2, 0.1] })), "radius");
        assert_eq!(path(serde_json::json!({ "cylinder": 3 })), "cylinder");
        assert!(stage.resolve(&serde_json::json!({ "ops": ["xor"] })).is_err());
    }
}
