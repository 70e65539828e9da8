//! The `push_sim` stage kind: pushing videos from the 2-D top-down simulator of `video::sim`
//! (`specs/video.md`, "Data") as a `frames` table.

use std::collections::BTreeMap;

use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use video::sim::{self, Family, SimConfig, Split};

use super::frames::{self, FRAMES};

/// The `push_sim` kind.
pub struct PushSim;

/// The split a `push_sim` stage simulates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SplitName {
    /// Training sequences: discs, boxes, L- and T-shapes in the seen palette, solid colors.
    Train,
    /// Held-out sequences of the same families and palette.
    TestSeen,
    /// Held-out families (crosses, U-shapes, triangles), a disjoint palette, striped textures.
    TestNovel,
}

impl SplitName {
    fn split(self) -> Split {
        match self {
            SplitName::Train => Split::Train,
            SplitName::TestSeen => Split::TestSeen,
            SplitName::TestNovel => Split::TestNovel,
        }
    }
}

/// The `with:` block of `push_sim`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct PushSimParams {
    /// Number of sequences; ids are 0..sequences.
    pub sequences: u32,
    /// Frames per sequence (10 frames a second).
    pub length: u32,
    /// Which split: `train`, `test_seen` or `test_novel`.
    pub split: SplitName,
    /// Image side in pixels (the table, 1 m × 1 m, fills the image).
    pub resolution: u32,
    /// Objects per sequence, [min, max] (1 to 4 in the spec).
    pub objects: [u32; 2],
    /// The scene is drawn at this many times the resolution and area-downsampled.
    pub supersample: u32,
    /// Physics steps between two frames (of 0.1 s / substeps each).
    pub substeps: u32,
    /// Standard deviation of the per-pixel sensor noise, in 8-bit levels (0: none).
    pub noise: f32,
}

impl Default for PushSimParams {
    fn default() -> Self {
        let c = SimConfig::default();
        Self {
            sequences: 256,
            length: c.length as u32,
            split: SplitName::Train,
            resolution: c.resolution as u32,
            objects: c.objects,
            supersample: c.supersample as u32,
            substeps: c.substeps as u32,
            noise: c.noise,
        }
    }
}

impl PushSimParams {
    fn config(&self) -> SimConfig {
        SimConfig {
            split: self.split.split(),
            length: self.length as usize,
            resolution: self.resolution as usize,
            supersample: self.supersample as usize,
            objects: self.objects,
            substeps: self.substeps as usize,
            noise: self.noise,
        }
    }
}

/// The frames table's metadata for a configuration.
fn metadata(c: &SimConfig) -> BTreeMap<String, String> {
    let n = c.resolution;
    let names = |f: &[Family]| f.iter().map(|f| f.name()).collect::<Vec<_>>().join(",");
    BTreeMap::from([
        (
            "pixel_convention".into(),
            format!(
                "{n}x{n} RGB, 8 bits, row-major HWC; row 0 is the table's far edge (y = +0.5 m), column 0 its left edge (x = -0.5 m); pixel (r, c) covers x in [-0.5 + c/{n}, -0.5 + (c+1)/{n}], y in [0.5 - (r+1)/{n}, 0.5 - r/{n}]; rendered at {}x and area-downsampled; sensor noise sd {} levels",
                c.supersample, c.noise
            ),
        ),
        (
            "frame".into(),
            "table frame: metres, origin at the table center, x right, y away from the arm's base; angles in radians counter-clockwise; object poses are their bounding-box centers".into(),
        ),
        (
            "simulator".into(),
            format!(
                "push_sim {} (rapier2d 0.36, enhanced-determinism; Coulomb table friction; {} physics steps a frame)",
                sim::VERSION, c.substeps
            ),
        ),
        ("fps".into(), sim::FPS.to_string()),
        ("state".into(), "end-effector x, y, z (m), pitch, yaw (rad); action: the commanded state of frame t+1".into()),
        ("split".into(), c.split.name().into()),
        ("families".into(), names(c.split.families())),
        ("palette".into(), c.split.palette().name.into()),
    ])
}

impl StageKind for PushSim {
    type Params = PushSimParams;
    const KIND: &'static str = "push_sim";
    const VERSION: u32 = 1;
    const DOC: &'static str = "pushing videos from a 2-D top-down simulator (rapier2d): a two-link arm's pusher disc, 1-4 objects, a random pushing policy, 64x64 RGB frames with state and action";
    const INPUTS: &'static [Port] = &[];
    const OUTPUTS: &'static [Port] = &[Port::new(
        "frames",
        FRAMES,
        "one row per frame: seq_id, t, split, image, state, action, objects",
    )];

    fn validate(p: &PushSimParams) -> Result<(), ParamError> {
        if p.sequences == 0 {
            return Err(ParamError::new("sequences", "must be at least 1"));
        }
        if p.length == 0 || p.length > u16::MAX as u32 {
            return Err(ParamError::new("length", format!("must be 1 to 65535, got {}", p.length)));
        }
        if !(16..=512).contains(&p.resolution) {
            return Err(ParamError::new(
                "resolution",
                format!("must be 16 to 512, got {}", p.resolution),
            ));
        }
        let [lo, hi] = p.objects;
        if lo > hi || hi > 8 {
            return Err(ParamError::new(
                "objects",
                format!("must be [min, max] with min ≤ max ≤ 8, got [{lo}, {hi}]"),
            ));
        }
        if !(1..=8).contains(&p.supersample) {
            return Err(ParamError::new(
                "supersample",
                format!("must be 1 to 8, got {}", p.supersample),
            ));
        }
        if !(1..=100).contains(&p.substeps) {
            return Err(ParamError::new(
                "substeps",
                format!("must be 1 to 100, got {}", p.substeps),
            ));
        }
        if !(p.noise.is_finite() && (0.0..=50.0).contains(&p.noise)) {
            return Err(ParamError::new("noise", format!("must be 0 to 50, got {}", p.noise)));
        }
        Ok(())
    }

    fn run(p: &PushSimParams, ctx: &Context) -> Result<Outputs, StageError> {
        let config = p.config();
        let ids: Vec<u32> = (0..p.sequences).collect();
        ctx.progress().set_total(p.sequences as u64);
        let mut sequences = Vec::with_capacity(ids.len());
        // Chunks keep progress moving; each sequence depends only on (seed, split, id).
        for chunk in ids.chunks(64) {
            let made: Vec<_> =
                chunk.par_iter().map(|&id| (id, sim::simulate(&config, ctx.seed(), id))).collect();
            sequences.extend(made);
            ctx.progress().advance(chunk.len() as u64);
        }
        let table =
            frames::to_table(config.resolution, config.split.name(), &sequences, metadata(&config));
        Ok(Outputs::from([("frames".to_string(), Artifact::Table(table))]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::video::frames::FramesView;

    fn run(params: serde_json::Value, seed: u64) -> arrow::record_batch::RecordBatch {
        let registry = crate::registry();
        let stage = registry.get("push_sim").unwrap();
        let resolved = stage.resolve(&params).unwrap();
        let out = stage.run(&resolved, &Context::for_test([], seed)).unwrap();
        match &out["frames"] {
            Artifact::Table(t) => t.clone(),
            other => panic!("not a table: {other:?}"),
        }
    }

    #[test]
    fn writes_the_specs_frames_table() {
        let table =
            run(serde_json::json!({ "sequences": 3, "length": 5, "split": "test_novel" }), 1);
        assert_eq!(table.num_rows(), 15);
        let names: Vec<&str> =
            table.schema_ref().fields().iter().map(|f| f.name().as_str()).collect();
        assert_eq!(names, ["seq_id", "t", "split", "image", "state", "action", "objects"]);
        let expected = frames::schema(64, std::collections::HashMap::new());
        assert_eq!(table.schema_ref().fields(), expected.fields());
        let meta = table.schema_ref().metadata();
        for key in [
            "pixel_convention",
            "simulator",
            "frame",
            "fps",
            "state",
            "split",
            "families",
            "palette",
            "resolution",
        ] {
            assert!(meta.contains_key(key), "metadata {key}");
        }
        assert_eq!(meta["families"], "cross,u_shape,triangle");
        let view = FramesView::new(&table).unwrap();
        assert_eq!(view.resolution, 64);
        assert_eq!(view.split(4), "test_novel");
        let row = view.row(2, 3).unwrap();
        assert_eq!((view.seq_id(row), view.t(row)), (2, 3));
        assert_eq!(view.image(row).len(), 64 * 64 * 3);
        assert_eq!(view.action(row - 1), view.state(row));
        // The Parquet round trip keeps the schema and the values.
        let bytes = engine::artifact::table_to_parquet(&table, &FRAMES).unwrap();
        let (back, ty) = engine::artifact::parquet_to_table(bytes).unwrap();
        assert_eq!(ty.as_deref(), Some("frames"));
        assert_eq!(back, table);
    }

    #[test]
    fn identical_with_one_or_two_threads() {
        let params = serde_json::json!({ "sequences": 6, "length": 8 });
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        let bytes = |t: &arrow::record_batch::RecordBatch| {
            engine::artifact::table_to_parquet(t, &FRAMES).unwrap()
        };
        let one = pool(1).install(|| bytes(&run(params.clone(), 7)));
        let two = pool(2).install(|| bytes(&run(params.clone(), 7)));
        assert_eq!(one, two);
        assert_ne!(one, bytes(&run(params, 8)));
    }

    #[test]
    fn bad_parameters_are_refused_with_their_path() {
        let registry = crate::registry();
        let stage = registry.get("push_sim").unwrap();
        let path = |v: serde_json::Value| stage.resolve(&v).unwrap_err().path;
        assert_eq!(path(serde_json::json!({ "sequences": 0 })), "sequences");
        assert_eq!(path(serde_json::json!({ "objects": [3, 2] })), "objects");
        assert_eq!(path(serde_json::json!({ "resolution": 8 })), "resolution");
        assert_eq!(path(serde_json::json!({ "noise": -1.0 })), "noise");
        assert!(stage.resolve(&serde_json::json!({ "split": "valid" })).is_err());
    }
}
