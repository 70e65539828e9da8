//! The `evaluate_policy` stage kind (`specs/visuomotor.md`, "Evaluation"): closed-loop episodes
//! in pick_sim, seeded, per task, object and condition, with the learned policy (encoder +
//! motor network) or the scripted expert as the reference, into a `success` table.
//!
//! | column | type | content |
//! |---|---|---|
//! | `policy` | `utf8` | `learned` or `expert` |
//! | `object`, `colour`, `task`, `condition` | `utf8` | what was asked, under which condition |
//! | `episodes`, `successes` | `uint32` | counts |
//! | `rate` | `float64` | successes / episodes |
//!
//! Episode k of a (task, object, condition) cell uses colour k mod 5 and the scene, noise and
//! disturbance streams of episode `(cell << 16) | k` under a seed derived from the stage's
//! (blake3 of it and `pipeline/evaluate_policy/v1`, so never a demonstration's scene), and the
//! learned policy and the expert meet the same scenes. Episodes run in parallel, each with its own copy of the
//! networks, and are counted in order: the table does not depend on the thread count.

use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, StringArray, UInt32Array};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use candle_core::Device;
use engine::{
    Artifact, ArtifactType, Context, Form, Outputs, ParamError, Port, StageError, StageKind,
};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use visuomotor::model::motor_train::MotorTrainer;
use visuomotor::model::vaegan::VaeGan;
use visuomotor::policy::{motor_input_len, LearnedPolicy};
use visuomotor::sampler::{Decision, Sampler, SamplerState, Sampling};
use visuomotor::sim::expert::Expert;
use visuomotor::sim::objects::{Color, ObjectKind};
use visuomotor::sim::rng::{EpisodeKey, Purpose};
use visuomotor::sim::runner::{run_episode, Condition, RunConfig};
use visuomotor::sim::task::{draw_scene, Scene, TaskKind};

use super::pick_sim::{ObjectName, TaskName};
use crate::artifacts::CHECKPOINT;
use crate::training::DeviceKind;

pub const SUCCESS: ArtifactType = ArtifactType { name: "success", form: Form::Table, version: 1 };

/// The `evaluate_policy` kind.
pub struct EvaluatePolicy;

/// Which policy runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PolicyName {
    /// The VAE-GAN's encoder and the motor network (inputs `encoder` and `motor`).
    #[default]
    Learned,
    /// The scripted expert (no inputs): the reference.
    Expert,
}

/// An evaluation condition, as pipelines name it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ConditionName {
    /// No disturbance.
    Benign,
    /// The object knocked out of the gripper or moved mid-episode.
    Physical,
    /// A moving distractor or an occluder.
    Visual,
}

impl ConditionName {
    pub(super) fn condition(self) -> Condition {
        match self {
            ConditionName::Benign => Condition::Benign,
            ConditionName::Physical => Condition::Physical,
            ConditionName::Visual => Condition::Visual,
        }
    }
}

/// The `with:` block of `evaluate_policy`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct EvaluatePolicyParams {
    /// `learned` or `expert`.
    pub policy: PolicyName,
    /// Any of `benign`, `physical`, `visual`.
    pub conditions: Vec<ConditionName>,
    /// Episodes per task, object and condition.
    pub episodes: u32,
    /// Tasks evaluated: `pick`, `push`.
    pub tasks: Vec<TaskName>,
    /// Target objects evaluated (episode k of a cell uses colour k mod 5).
    pub objects: Vec<ObjectName>,
    /// Distractors per scene, [min, max].
    pub distractors: [u32; 2],
    /// Image side for the expert (a learned policy uses its encoder's).
    pub resolution: u32,
    /// `cpu` or `cuda`.
    pub device: DeviceKind,
}

impl Default for EvaluatePolicyParams {
    fn default() -> Self {
        Self {
            policy: PolicyName::Learned,
            conditions: vec![ConditionName::Benign, ConditionName::Physical, ConditionName::Visual],
            episodes: 20,
            tasks: vec![TaskName::Pick, TaskName::Push],
            objects: ObjectName::all(),
            distractors: [1, 3],
            resolution: 64,
            device: DeviceKind::Cpu,
        }
    }
}

impl StageKind for EvaluatePolicy {
    type Params = EvaluatePolicyParams;
    const KIND: &'static str = "evaluate_policy";
    const VERSION: u32 = 1;
    const DOC: &'static str = "runs a policy (learned or the scripted expert) in closed loop in pick_sim: success per task, object and condition";
    const INPUTS: &'static [Port] = &[
        Port::optional("encoder", CHECKPOINT, "a train_vaegan checkpoint (learned policy)"),
        Port::optional("motor", CHECKPOINT, "a train_motor checkpoint (learned policy)"),
        Port::optional(
            "sampler",
            CHECKPOINT,
            "a train_rl_sampler checkpoint: the RL module decides when the mixture is sampled away from its mode",
        ),
    ];
    const OUTPUTS: &'static [Port] = &[Port::new(
        "success",
        SUCCESS,
        "episodes and successes per policy, object, colour, task and condition",
    )];

    fn needs(p: &Self::Params) -> engine::Needs {
        p.device.needs()
    }

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        validate_episodes(p.episodes, &p.conditions, &p.tasks, &p.objects, p.distractors)?;
        if p.resolution < 16 || p.resolution > 256 || p.resolution % 4 != 0 {
            return Err(ParamError::new("resolution", "must be a multiple of 4 from 16 to 256"));
        }
        p.device.validate("device")
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let device = p.device.device()?;
        let learned = match p.policy {
            PolicyName::Expert => None,
            PolicyName::Learned => Some(Learned::from_ports(ctx, &device)?),
        };
        let sampler = match ctx.optional_file("sampler") {
            None => None,
            Some(_) if learned.is_none() => {
                return Err(StageError::bad_input("sampler", "the expert takes no sampler"));
            }
            Some(bytes) => Some(
                SamplerState::from_bytes(bytes)
                    .map_err(|e| StageError::bad_input("sampler", e.to_string()))?
                    .sampler,
            ),
        };
        let resolution = learned.as_ref().map_or(p.resolution as usize, |l| l.resolution);
        // Evaluation scenes come from their own seed, never the demonstrations' streams.
        let base = derived_seed("pipeline/evaluate_policy/v1", ctx.seed());
        let mut cells = Vec::new();
        for task in &p.tasks {
            for object in &p.objects {
                for condition in &p.conditions {
                    cells.push((task.kind(), object.kind(), condition.condition()));
                }
            }
        }
        let episodes: Vec<(usize, u32)> =
            (0..cells.len()).flat_map(|c| (0..p.episodes).map(move |k| (c, k))).collect();
        ctx.progress().set_total(episodes.len() as u64);
        let outcomes: Vec<(usize, Color, bool)> = episodes
            .par_iter()
            .map(|&(c, k)| {
                let (kind, object, condition) = cells[c];
                let colour = Color::ALL[k as usize % Color::ALL.len()];
                let key = EpisodeKey { seed: base, id: (c as u32) << 16 | k, attempt: 0 };
                let scene = draw_scene(
                    kind,
                    object,
                    colour,
                    p.distractors,
                    &mut key.stream(Purpose::Scene),
                );
                let config = RunConfig { resolution, condition, ..RunConfig::default() };
                let success = match &learned {
                    None => {
                        let mut expert = Expert::new(scene.task, key.stream(Purpose::Expert));
                        run_episode(&scene, &key, &config, &mut expert).success
                    }
                    Some(nets) => nets.episode(&scene, &key, &config, sampler)?.0,
                };
                ctx.progress().advance(1);
                Ok((c, colour, success))
            })
            .collect::<Result<_, StageError>>()?;
        let policy = match p.policy {
            PolicyName::Learned => "learned",
            PolicyName::Expert => "expert",
        };
        let table = success_table(policy, &cells, &outcomes).map_err(StageError::other)?;
        Ok(Outputs::from([("success".to_string(), Artifact::Table(table))]))
    }
}

/// A seed of its own for a stage's episodes: the first 8 bytes of blake3 over `tag`, a zero
/// byte and `seed`, so that no scene of one purpose (evaluation, RL training) is another's or a
/// demonstration's.
pub(super) fn derived_seed(tag: &str, seed: u64) -> u64 {
    let mut h = blake3::Hasher::new();
    h.update(tag.as_bytes());
    h.update(b"\0");
    h.update(&seed.to_le_bytes());
    u64::from_le_bytes(h.finalize().as_bytes()[..8].try_into().expect("8 bytes"))
}

/// The checks of what closed-loop episodes run (`evaluate_policy`, `train_rl_sampler`): at
/// least one episode, condition, task and object, and 0 ≤ min ≤ max ≤ 3 distractors.
pub(super) fn validate_episodes(
    episodes: u32,
    conditions: &[ConditionName],
    tasks: &[TaskName],
    objects: &[ObjectName],
    distractors: [u32; 2],
) -> Result<(), ParamError> {
    if episodes == 0 {
        return Err(ParamError::new("episodes", "must be at least 1"));
    }
    for (path, empty) in [
        ("conditions", conditions.is_empty()),
        ("tasks", tasks.is_empty()),
        ("objects", objects.is_empty()),
    ] {
        if empty {
            return Err(ParamError::new(path, "must name at least one"));
        }
    }
    if distractors[0] > distractors[1] || distractors[1] > 3 {
        return Err(ParamError::new("distractors", "must be [min, max] with min ≤ max ≤ 3"));
    }
    Ok(())
}

/// The learned policy's networks, as the bytes each episode decodes its own copy of.
pub(super) struct Learned<'a> {
    encoder: &'a [u8],
    motor: &'a [u8],
    device: Device,
    /// The encoder's image side.
    pub resolution: usize,
}

impl<'a> Learned<'a> {
    /// The networks of the `encoder` and `motor` input ports, checked to fit each other.
    pub fn from_ports(ctx: &'a Context, device: &Device) -> Result<Self, StageError> {
        let need = |port: &str| {
            ctx.optional_file(port).ok_or_else(|| {
                StageError::bad_input(port, "the learned policy needs it (or use `policy: expert`)")
            })
        };
        let (encoder, motor) = (need("encoder")?, need("motor")?);
        let vaegan = VaeGan::from_bytes(encoder, device)
            .map_err(|e| StageError::bad_input("encoder", e.to_string()))?;
        let trainer = MotorTrainer::from_bytes(motor, device)
            .map_err(|e| StageError::bad_input("motor", e.to_string()))?;
        let want = motor_input_len(vaegan.config.latent, trainer.proprioception);
        if trainer.motor.config().input != want {
            return Err(StageError::bad_input(
                "motor",
                "it was trained on latents of another size than the encoder's",
            ));
        }
        let resolution = vaegan.config.resolution;
        Ok(Self { encoder, motor, device: device.clone(), resolution })
    }

    /// One episode of `scene` with its own copy of the networks, the RL sampling module
    /// acting when given (its stream [`Purpose::Sampler`] of `key`): success and the
    /// sampler's decisions.
    pub fn episode(
        &self,
        scene: &Scene,
        key: &EpisodeKey,
        config: &RunConfig,
        sampler: Option<Sampler>,
    ) -> Result<(bool, Vec<Decision>), StageError> {
        let mut vaegan =
            VaeGan::from_bytes(self.encoder, &self.device).map_err(StageError::other)?;
        let trainer =
            MotorTrainer::from_bytes(self.motor, &self.device).map_err(StageError::other)?;
        let mut policy =
            LearnedPolicy::new(&mut vaegan, &trainer.motor, trainer.proprioception, &scene.task)
                .map_err(StageError::other)?;
        if let Some(s) = sampler {
            policy = policy.with_sampling(Sampling::new(s, key.stream(Purpose::Sampler)));
        }
        let outcome = run_episode(scene, key, config, &mut policy);
        if let Some(e) = policy.error {
            return Err(StageError::failed(format!("the learned policy failed: {e}")));
        }
        let decisions = policy.sampling.map(|s| s.decisions).unwrap_or_default();
        Ok((outcome.success, decisions))
    }
}

/// One row per (cell, colour) that ran, in cell then colour order.
fn success_table(
    policy: &str,
    cells: &[(TaskKind, ObjectKind, Condition)],
    outcomes: &[(usize, Color, bool)],
) -> Result<RecordBatch, arrow::error::ArrowError> {
    let mut counts = std::collections::BTreeMap::<(usize, usize), (u32, u32)>::new();
    for &(c, colour, success) in outcomes {
        let k = Color::ALL.iter().position(|&x| x == colour).expect("listed");
        let e = counts.entry((c, k)).or_default();
        e.0 += 1;
        e.1 += success as u32;
    }
    let text = |f: &dyn Fn(usize, usize) -> &'static str| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(counts.keys().map(|&(c, k)| f(c, k))))
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(counts.keys().map(|_| policy))),
        text(&|c, _| cells[c].1.name()),
        text(&|_, k| Color::ALL[k].name()),
        text(&|c, _| cells[c].0.name()),
        text(&|c, _| cells[c].2.name()),
        Arc::new(UInt32Array::from_iter_values(counts.values().map(|v| v.0))),
        Arc::new(UInt32Array::from_iter_values(counts.values().map(|v| v.1))),
        Arc::new(Float64Array::from_iter_values(counts.values().map(|v| v.1 as f64 / v.0 as f64))),
    ];
    RecordBatch::try_new(Arc::new(success_schema()), columns)
}

/// The schema of the `success` table (see the module documentation).
pub fn success_schema() -> Schema {
    let utf8 = |n: &str| Field::new(n, DataType::Utf8, false);
    Schema::new(vec![
        utf8("policy"),
        utf8("object"),
        utf8("colour"),
        utf8("task"),
        utf8("condition"),
        Field::new("episodes", DataType::UInt32, false),
        Field::new("successes", DataType::UInt32, false),
        Field::new("rate", DataType::Float64, false),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::visuomotor::testing::{pipeline, run};
    use arrow::array::AsArray;
    use arrow::datatypes::{Float64Type, UInt32Type};
    use serde_json::json;

    fn table(out: &Outputs) -> RecordBatch {
        match &out["success"] {
            Artifact::Table(t) => t.clone(),
            other => panic!("not a table: {other:?}"),
        }
    }

    #[test]
    fn the_expert_succeeds_and_the_table_is_the_same_with_one_or_two_threads() {
        let params = json!({"policy": "expert", "conditions": ["benign", "physical"], "episodes": 5,
            "tasks": ["pick", "push"], "objects": ["ball"], "resolution": 32});
        let in_pool = |threads| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| table(&run("evaluate_policy", params.clone(), vec![]).unwrap()))
        };
        let t = in_pool(2);
        assert_eq!(t, in_pool(1));
        // 2 tasks × 2 conditions × 5 colours (one episode each).
        assert_eq!(t.num_rows(), 20);
        let episodes: u32 = t.column(5).as_primitive::<UInt32Type>().values().iter().sum();
        let successes: u32 = t.column(6).as_primitive::<UInt32Type>().values().iter().sum();
        assert_eq!(episodes, 20);
        assert!(successes >= 19, "{successes} of 20");
        let rate = t.column(7).as_primitive::<Float64Type>();
        assert!(rate.values().iter().all(|r| (0.0..=1.0).contains(r)));
        assert!(t.column(0).as_string::<i32>().iter().all(|p| p == Some("expert")));
    }

    #[test]
    fn a_learned_policy_runs_in_closed_loop_and_missing_networks_are_named() {
        let (demos, vaegan, latents) = pipeline();
        let params =
            json!({"conditions": ["benign"], "episodes": 2, "tasks": ["pick"], "objects": ["box"]});
        for cell in ["lstm", "bilstm_attention"] {
            let motor = run(
                "train_motor",
                json!({"cell": cell, "attention_window": 3, "layers": 1, "hidden": 8, "components": 2,
                    "window": 6, "iterations": 2, "batch_size": 2}),
                vec![("latents", latents.clone()), ("demos", demos.clone())],
            )
            .unwrap()
            .remove("checkpoint")
            .unwrap();
            let t = table(
                &run(
                    "evaluate_policy",
                    params.clone(),
                    vec![("encoder", vaegan.clone()), ("motor", motor)],
                )
                .unwrap(),
            );
            assert_eq!(t.num_rows(), 2, "{cell}");
            assert!(t.column(0).as_string::<i32>().iter().all(|p| p == Some("learned")));
        }
        let e = run("evaluate_policy", params.clone(), vec![("encoder", vaegan.clone())])
            .unwrap_err()
            .to_string();
        assert!(e.contains("motor"), "{e}");
        // The encoder's checkpoint where the motor network's belongs.
        let e =
            run("evaluate_policy", params, vec![("encoder", vaegan.clone()), ("motor", vaegan)])
                .unwrap_err()
                .to_string();
        assert!(e.contains("motor"), "{e}");
    }
}
