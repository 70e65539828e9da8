//! The `pick_sim` stage kind: the scripted expert's demonstrations in the picking simulator of
//! `visuomotor::sim` (`specs/visuomotor.md`, "Data") as a `demos` table.

use std::collections::BTreeMap;

use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use visuomotor::sim::objects::{Color, ObjectKind};
use visuomotor::sim::task::TaskKind;
use visuomotor::sim::{self, DemoConfig};

use super::demos::{self, DEMOS};

/// The `pick_sim` kind.
pub struct PickSim;

/// A task of `pick_sim`.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum TaskName {
    /// "pick up ⟨colour⟩ ⟨object⟩": grasp the target and hold it up.
    Pick,
    /// "push ⟨colour⟩ ⟨object⟩ to the left/right": move it 8 cm or more that way.
    Push,
}

/// An object of `pick_sim`.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum ObjectName {
    Bowl,
    Towel,
    Ball,
    Plate,
    Dumbbell,
    Box,
}

/// A color of `pick_sim`.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum ColourName {
    Red,
    White,
    Blue,
    Yellow,
    Black,
}

impl TaskName {
    pub fn kind(self) -> TaskKind {
        match self {
            TaskName::Pick => TaskKind::Pick,
            TaskName::Push => TaskKind::Push,
        }
    }
}

impl ObjectName {
    /// Every object, in the spec's order.
    pub fn all() -> Vec<ObjectName> {
        use ObjectName::*;
        vec![Bowl, Towel, Ball, Plate, Dumbbell, Box]
    }

    pub fn kind(self) -> ObjectKind {
        match self {
            ObjectName::Bowl => ObjectKind::Bowl,
            ObjectName::Towel => ObjectKind::Towel,
            ObjectName::Ball => ObjectKind::Ball,
            ObjectName::Plate => ObjectKind::Plate,
            ObjectName::Dumbbell => ObjectKind::Dumbbell,
            ObjectName::Box => ObjectKind::Box,
        }
    }
}

impl ColourName {
    pub fn color(self) -> Color {
        match self {
            ColourName::Red => Color::Red,
            ColourName::White => Color::White,
            ColourName::Blue => Color::Blue,
            ColourName::Yellow => Color::Yellow,
            ColourName::Black => Color::Black,
        }
    }
}

/// The `with:` block of `pick_sim`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct PickSimParams {
    /// The tasks demonstrated: `pick`, `push`.
    pub tasks: Vec<TaskName>,
    /// The target objects: `bowl`, `towel`, `ball`, `plate`, `dumbbell`, `box`.
    pub objects: Vec<ObjectName>,
    /// The target colors: `red`, `white`, `blue`, `yellow`, `black`.
    pub colours: Vec<ColourName>,
    /// Demonstrations of each task for each (object, colour) pair; ids run over task, object,
    /// colour, then this count.
    pub demos_per_pair: u32,
    /// Distractors per scene, [min, max] (1 to 3 in the spec).
    pub distractors: [u32; 2],
    /// Image side in pixels (the table, 1 m × 1 m, fills the image); a multiple of 4, so that
    /// the 4×4 attention mask covers whole pixels.
    pub resolution: u32,
    /// Fraction of demonstrations in which a physical disturbance (a pick's target knocked out
    /// of the gripper, a push's target shoved aside) happens and the expert recovers.
    pub disturbed: f32,
}

impl Default for PickSimParams {
    fn default() -> Self {
        let c = DemoConfig::default();
        Self {
            tasks: vec![TaskName::Pick, TaskName::Push],
            objects: ObjectName::all(),
            colours: vec![
                ColourName::Red,
                ColourName::White,
                ColourName::Blue,
                ColourName::Yellow,
                ColourName::Black,
            ],
            demos_per_pair: 4,
            distractors: c.distractors,
            resolution: c.resolution as u32,
            disturbed: 0.2,
        }
    }
}

impl PickSimParams {
    fn config(&self) -> DemoConfig {
        DemoConfig {
            resolution: self.resolution as usize,
            distractors: self.distractors,
            disturbed: self.disturbed,
            ..DemoConfig::default()
        }
    }

    fn specs(&self) -> Vec<sim::DemoSpec> {
        let tasks: Vec<_> = self.tasks.iter().map(|t| t.kind()).collect();
        let objects: Vec<_> = self.objects.iter().map(|o| o.kind()).collect();
        let colors: Vec<_> = self.colours.iter().map(|c| c.color()).collect();
        sim::demo_specs(&tasks, &objects, &colors, self.demos_per_pair)
    }
}

/// The most demonstrations one stage makes (each is 40 frames of `resolution²·3` bytes).
const MAX_DEMOS: u64 = 100_000;

fn no_duplicates<T: Ord + Copy + std::fmt::Debug>(
    path: &str,
    values: &[T],
) -> Result<(), ParamError> {
    if values.is_empty() {
        return Err(ParamError::new(path, "must name at least one"));
    }
    let mut sorted = values.to_vec();
    sorted.sort();
    if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
        return Err(ParamError::new(path, format!("names {:?} twice", w[0]).to_lowercase()));
    }
    Ok(())
}

/// The demos table's metadata.
fn metadata(p: &PickSimParams) -> BTreeMap<String, String> {
    let n = p.resolution;
    BTreeMap::from([
        (
            "pixel_convention".into(),
            format!(
                "{n}x{n} RGB, 8 bits, row-major HWC; row 0 is the table's far edge (y = +0.5 m), column 0 its left edge (x = -0.5 m); rendered at {}x and area-downsampled; sensor noise sd {} levels",
                DemoConfig::default().supersample,
                DemoConfig::default().noise
            ),
        ),
        (
            "joints".into(),
            "q0 shoulder angle from +x, q1..q4 relative link angles (rad; links 0.42, 0.36, 0.22, 0.12, 0.06 m from the base at (0, -0.62)), lift height (m), gripper opening (m, 0 closed to 0.13 open); the arm's joints in frame t, the targets commanded at t are row t+1".into(),
        ),
        (
            "attention".into(),
            "the target's segmentation, 28x28 cells over the table (row 0 the far edge), one byte a cell: covered fraction x 255; the task-focused frame max-pools it 7x7 to 4x4, thresholds, upsamples and multiplies it into the image".into(),
        ),
        (
            "simulator".into(),
            format!(
                "pick_sim {} on push_sim {} (rapier2d 0.36, enhanced-determinism; {} physics steps a frame)",
                sim::VERSION,
                video::sim::VERSION,
                DemoConfig::default().substeps
            ),
        ),
        ("fps".into(), video::sim::FPS.to_string()),
        ("length".into(), sim::DEMO_LENGTH.to_string()),
    ])
}

impl StageKind for PickSim {
    type Params = PickSimParams;
    const KIND: &'static str = "pick_sim";
    const VERSION: u32 = 1;
    const DOC: &'static str = "expert demonstrations in a 2-D picking simulator (push_sim's world with a five-link arm, lift and gripper): pick and push tasks from text commands, 40 frames each with 7 joint values and the target's 28x28 attention";
    const INPUTS: &'static [Port] = &[];
    const OUTPUTS: &'static [Port] = &[Port::new(
        "demos",
        DEMOS,
        "one row per frame: demo_id, t, task, command, object, colour, image, joints, attention, disturbance",
    )];

    fn validate(p: &PickSimParams) -> Result<(), ParamError> {
        no_duplicates("tasks", &p.tasks)?;
        no_duplicates("objects", &p.objects)?;
        no_duplicates("colours", &p.colours)?;
        if p.demos_per_pair == 0 {
            return Err(ParamError::new("demos_per_pair", "must be at least 1"));
        }
        let total =
            (p.tasks.len() * p.objects.len() * p.colours.len()) as u64 * p.demos_per_pair as u64;
        if total > MAX_DEMOS {
            return Err(ParamError::new(
                "demos_per_pair",
                format!("{total} demonstrations in all, at most {MAX_DEMOS}"),
            ));
        }
        let [lo, hi] = p.distractors;
        if lo > hi || hi > 4 {
            return Err(ParamError::new(
                "distractors",
                format!("must be [min, max] with min ≤ max ≤ 4, got [{lo}, {hi}]"),
            ));
        }
        if !(16..=256).contains(&p.resolution) || !p.resolution.is_multiple_of(4) {
            return Err(ParamError::new(
                "resolution",
                format!("must be a multiple of 4 from 16 to 256, got {}", p.resolution),
            ));
        }
        if !(p.disturbed.is_finite() && (0.0..=1.0).contains(&p.disturbed)) {
            return Err(ParamError::new(
                "disturbed",
                format!("must be 0 to 1, got {}", p.disturbed),
            ));
        }
        Ok(())
    }

    fn run(p: &PickSimParams, ctx: &Context) -> Result<Outputs, StageError> {
        let config = p.config();
        let specs = p.specs();
        ctx.progress().set_total(specs.len() as u64);
        let mut made = Vec::with_capacity(specs.len());
        // Chunks keep progress moving; each demonstration depends only on (seed, id).
        for chunk in specs.chunks(32) {
            let part: Vec<_> =
                chunk.par_iter().map(|&s| sim::demo(&config, ctx.seed(), s)).collect();
            made.extend(part);
            ctx.progress().advance(chunk.len() as u64);
        }
        if let Some(d) = made.iter().find(|d| !d.success) {
            return Err(StageError::Failed(format!(
                "the expert failed demonstration {} (\"{}\") in {} attempts: this is a bug in pick_sim",
                d.spec.id, d.command, d.attempts
            )));
        }
        let table = demos::to_table(config.resolution, &made, metadata(p));
        Ok(Outputs::from([("demos".to_string(), Artifact::Table(table))]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::visuomotor::demos::DemosView;

    fn run(params: serde_json::Value, seed: u64) -> arrow::record_batch::RecordBatch {
        let registry = crate::registry();
        let stage = registry.get("pick_sim").unwrap();
        let resolved = stage.resolve(&params).unwrap();
        let out = stage.run(&resolved, &Context::for_test([], seed)).unwrap();
        match &out["demos"] {
            Artifact::Table(t) => t.clone(),
            other => panic!("not a table: {other:?}"),
        }
    }

    #[test]
    fn writes_the_specs_demos_table() {
        let params = serde_json::json!({
            "objects": ["bowl", "dumbbell"], "colours": ["red"], "demos_per_pair": 2,
            "resolution": 32, "disturbed": 0.5,
        });
        let table = run(params, 1);
        assert_eq!(table.num_rows(), 2 * 2 * 2 * 40);
        let names: Vec<&str> =
            table.schema_ref().fields().iter().map(|f| f.name().as_str()).collect();
        assert_eq!(
            names,
            [
                "demo_id",
                "t",
                "task",
                "command",
                "object",
                "colour",
                "image",
                "joints",
                "attention",
                "disturbance"
            ]
        );
        let expected = demos::schema(32, std::collections::HashMap::new());
        assert_eq!(table.schema_ref().fields(), expected.fields());
        for key in
            ["pixel_convention", "joints", "attention", "simulator", "fps", "length", "resolution"]
        {
            assert!(table.schema_ref().metadata().contains_key(key), "metadata {key}");
        }
        let view = DemosView::new(&table).unwrap();
        assert_eq!(view.resolution, 32);
        // Ids run over task, object, colour, then the count; rows by id, then t.
        let row = |id: usize, t: usize| id * 40 + t;
        assert_eq!((view.demo_id(row(5, 3)), view.t(row(5, 3))), (5, 3));
        assert_eq!((view.task(row(0, 0)), view.object(row(0, 0))), ("pick", "bowl"));
        assert_eq!(view.command(row(2, 0)), "pick up red dumbbell");
        assert_eq!((view.task(row(4, 0)), view.colour(row(4, 0))), ("push", "red"));
        assert!(view.command(row(4, 0)).starts_with("push red bowl to the "));
        let disturbed = (0..8).filter(|&d| view.disturbance(row(d, 0)) == "physical").count();
        assert!((1..8).contains(&disturbed), "{disturbed} of 8 disturbed at 0.5");
        assert!((0..8).all(|d| ["benign", "physical"].contains(&view.disturbance(row(d, 0)))));
        // The target shows in its attention, and the masked frame keeps some of the image.
        let r = row(0, 0);
        assert!(view.attention(r).iter().filter(|&&v| v > 128).count() >= 5);
        let masked = view.masked_image(r, 128);
        assert!(
            masked.iter().any(|&v| v > 0) && masked.iter().filter(|&&v| v == 0).count() > 32 * 32
        );
        // The arm moves (the joints are not constant over a demonstration).
        assert_ne!(view.joints(row(0, 0)), view.joints(row(0, 20)));
        let bytes = engine::artifact::table_to_parquet(&table, &DEMOS).unwrap();
        let (back, ty) = engine::artifact::parquet_to_table(bytes).unwrap();
        assert_eq!(ty.as_deref(), Some("demos"));
        assert_eq!(back, table);
    }

    #[test]
    fn identical_with_one_or_two_threads() {
        let params = serde_json::json!({
            "objects": ["towel", "ball"], "colours": ["blue", "black"], "demos_per_pair": 1,
            "resolution": 32, "disturbed": 0.5,
        });
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        let bytes = |t: &arrow::record_batch::RecordBatch| {
            engine::artifact::table_to_parquet(t, &DEMOS).unwrap()
        };
        let one = pool(1).install(|| bytes(&run(params.clone(), 7)));
        let two = pool(2).install(|| bytes(&run(params.clone(), 7)));
        assert_eq!(one, two);
        assert_ne!(one, bytes(&run(params, 8)));
    }

    #[test]
    fn bad_parameters_are_refused_with_their_path() {
        let registry = crate::registry();
        let stage = registry.get("pick_sim").unwrap();
        let error = |v: serde_json::Value| stage.resolve(&v).unwrap_err();
        let path = |v: serde_json::Value| error(v).path;
        assert_eq!(path(serde_json::json!({ "demos_per_pair": 0 })), "demos_per_pair");
        assert_eq!(path(serde_json::json!({ "distractors": [3, 1] })), "distractors");
        assert_eq!(path(serde_json::json!({ "resolution": 30 })), "resolution");
        assert_eq!(path(serde_json::json!({ "disturbed": 1.5 })), "disturbed");
        assert_eq!(path(serde_json::json!({ "tasks": [] })), "tasks");
        let twice = error(serde_json::json!({ "objects": ["ball", "ball"] }));
        assert_eq!((twice.path.as_str(), twice.message.as_str()), ("objects", "names ball twice"));
        assert_eq!(path(serde_json::json!({ "demos_per_pair": 100_000 })), "demos_per_pair");
        assert!(stage.resolve(&serde_json::json!({ "objects": ["cup"] })).is_err());
        assert!(stage.resolve(&serde_json::json!({ "colors": ["red"] })).is_err());
        let ok = stage.resolve(&serde_json::json!({})).unwrap();
        assert_eq!(ok["distractors"], serde_json::json!([1, 3]));
        assert_eq!(ok["tasks"], serde_json::json!(["pick", "push"]));
    }
}
