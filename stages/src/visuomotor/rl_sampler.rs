//! The `train_rl_sampler` stage kind (`specs/visuomotor.md`, "RL sampling module"): REINFORCE
//! for the small policy of `visuomotor::sampler` that decides, frame by frame, when the motor
//! network's mixture is sampled away from its mode, rewarded by the task's success in closed
//! loop in pick_sim.
//!
//! Each iteration runs `episodes` episodes of the learned policy (the `encoder` and `motor`
//! inputs) with the sampler acting; episode n of the run (n = iteration · episodes + b) asks task
//! `tasks[n mod T]`, object `objects[⌊n / T⌋ mod O]`, colour n mod 5, under condition
//! `conditions[n mod C]`, on a scene of its own seed (blake3 of the stage's and
//! `pipeline/train_rl_sampler/v1`, so never an evaluation's or a demonstration's). The weights
//! move by `lr` times the REINFORCE direction with the baseline before the update; the
//! baseline then moves toward the batch's mean reward (`baseline ← decay · baseline +
//! (1 − decay) · mean`).
//!
//! The log (artifact `log`) has one row per iteration: `iteration` (uint64), `reward` (mean
//! success of its episodes), `sampled` (share of frames sampled away from the mode),
//! `baseline` (after the update) (float64). Episodes run in parallel and are reduced in order,
//! so checkpoint and log do not depend on the thread count; a resumed run ends byte-identical.

use std::sync::Arc;

use arrow::array::{ArrayRef, AsArray, Float64Array, UInt64Array};
use arrow::datatypes::{DataType, Field, Float64Type, Schema, UInt64Type};
use arrow::record_batch::RecordBatch;
use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use train::driver::Training;
use visuomotor::sampler::{Decision, Sampler, SamplerState, FORMAT};
use visuomotor::sim::objects::Color;
use visuomotor::sim::rng::{EpisodeKey, Purpose};
use visuomotor::sim::runner::RunConfig;
use visuomotor::sim::task::draw_scene;

use super::evaluate_policy::{derived_seed, validate_episodes, ConditionName, Learned};
use super::pick_sim::{ObjectName, TaskName};
use crate::artifacts::{CHECKPOINT, LOG};
use crate::training::{
    checkpoint_iteration, checkpoint_state, log_from_parquet, log_to_parquet, DeviceKind,
    EngineHost,
};

/// The `train_rl_sampler` kind.
pub struct TrainRlSampler;

/// The `with:` block of `train_rl_sampler`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TrainRlSamplerParams {
    /// REINFORCE updates (more when resuming).
    pub iterations: u64,
    /// Episodes per iteration (the REINFORCE batch).
    pub episodes: u32,
    /// Step size of the weights.
    pub lr: f64,
    /// The untrained sampler's probability of sampling away from the mode, whatever it sees.
    pub initial: f64,
    /// Weight of the old baseline when it moves toward a batch's mean reward.
    pub baseline_decay: f64,
    /// Conditions the episodes cycle through (disturbances are what the module is for).
    pub conditions: Vec<ConditionName>,
    /// Tasks the episodes cycle through.
    pub tasks: Vec<TaskName>,
    /// Target objects the episodes cycle through (colours cycle through all five).
    pub objects: Vec<ObjectName>,
    /// Distractors per scene, [min, max].
    pub distractors: [u32; 2],
    /// `cpu` or `cuda`.
    pub device: DeviceKind,
}

impl Default for TrainRlSamplerParams {
    fn default() -> Self {
        Self {
            iterations: 50,
            episodes: 16,
            lr: 0.5,
            initial: 0.05,
            baseline_decay: 0.9,
            conditions: vec![ConditionName::Physical],
            tasks: vec![TaskName::Pick, TaskName::Push],
            objects: ObjectName::all(),
            distractors: [1, 3],
            device: DeviceKind::Cpu,
        }
    }
}

impl StageKind for TrainRlSampler {
    type Params = TrainRlSamplerParams;
    const KIND: &'static str = "train_rl_sampler";
    const VERSION: u32 = 1;
    const DOC: &'static str = "trains the RL sampling module by REINFORCE: when the motor network's mixture is sampled away from its mode, rewarded by closed-loop success";
    const INPUTS: &'static [Port] = &[
        Port::new("encoder", CHECKPOINT, "a train_vaegan checkpoint"),
        Port::new("motor", CHECKPOINT, "a train_motor checkpoint on that encoder's latents"),
        Port::optional("resume", CHECKPOINT, "a checkpoint to continue from"),
    ];
    const OUTPUTS: &'static [Port] = &[
        Port::new("checkpoint", CHECKPOINT, "the sampler's weights, baseline, iteration"),
        Port::new("log", LOG, "one row per iteration: mean reward, share sampled, baseline"),
    ];

    fn needs(p: &Self::Params) -> engine::Needs {
        p.device.needs()
    }

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        if !(p.lr.is_finite() && p.lr > 0.0) {
            return Err(ParamError::new("lr", "must be a positive number"));
        }
        if !(p.initial > 0.0 && p.initial < 1.0) {
            return Err(ParamError::new("initial", "must be a probability in (0, 1)"));
        }
        if !(0.0..1.0).contains(&p.baseline_decay) {
            return Err(ParamError::new("baseline_decay", "must be in [0, 1)"));
        }
        validate_episodes(p.episodes, &p.conditions, &p.tasks, &p.objects, p.distractors)?;
        p.device.validate("device")
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let device = p.device.device()?;
        let nets = Learned::from_ports(ctx, &device)?;
        let mut state = match ctx.optional_file("resume") {
            Some(bytes) => SamplerState::from_bytes(bytes)
                .map_err(|e| StageError::bad_input("resume", e.to_string()))?,
            None => SamplerState {
                sampler: Sampler::constant(p.initial),
                baseline: 0.0,
                iteration: 0,
                seed: ctx.seed(),
            },
        };
        let base = derived_seed("pipeline/train_rl_sampler/v1", ctx.seed());
        let mut run = Run { state: &mut state, nets: &nets, params: p, base };
        let rows = train::driver::drive(&mut run, p.iterations, &EngineHost(ctx))?;
        let bytes = state.to_bytes().map_err(StageError::other)?;
        Ok(Outputs::from([
            ("checkpoint".to_string(), Artifact::File(bytes)),
            ("log".to_string(), Artifact::Table(log_table(&rows).map_err(StageError::other)?)),
        ]))
    }
}

/// One log row: the iteration done, mean reward, share sampled, baseline after.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LogRow {
    pub iteration: u64,
    pub reward: f64,
    pub sampled: f64,
    pub baseline: f64,
}

/// The log table of `rows` (see the module documentation).
pub fn log_table(rows: &[LogRow]) -> Result<RecordBatch, arrow::error::ArrowError> {
    let f64s = |n: &str| Field::new(n, DataType::Float64, false);
    let schema = Schema::new(vec![
        Field::new("iteration", DataType::UInt64, false),
        f64s("reward"),
        f64s("sampled"),
        f64s("baseline"),
    ]);
    let col = |f: fn(&LogRow) -> f64| -> ArrayRef {
        Arc::new(Float64Array::from_iter_values(rows.iter().map(f)))
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.iteration))),
        col(|r| r.reward),
        col(|r| r.sampled),
        col(|r| r.baseline),
    ];
    RecordBatch::try_new(Arc::new(schema), columns)
}

struct Run<'a> {
    state: &'a mut SamplerState,
    nets: &'a Learned<'a>,
    params: &'a TrainRlSamplerParams,
    base: u64,
}

impl Run<'_> {
    /// The episodes of the next iteration: reward and decisions each, in order.
    fn episodes(&self) -> Result<Vec<(f64, Vec<Decision>)>, StageError> {
        let p = self.params;
        let first = self.state.iteration * p.episodes as u64;
        let sampler = self.state.sampler;
        (0..p.episodes as u64)
            .into_par_iter()
            .map(|b| {
                let n = first + b;
                let (t, o) = (p.tasks.len() as u64, p.objects.len() as u64);
                let task = p.tasks[(n % t) as usize].kind();
                let object = p.objects[((n / t) % o) as usize].kind();
                let colour = Color::ALL[(n % Color::ALL.len() as u64) as usize];
                let condition = p.conditions[(n % p.conditions.len() as u64) as usize].condition();
                let id = u32::try_from(n).map_err(|_| {
                    StageError::failed("more than 2³² training episodes".to_string())
                })?;
                let key = EpisodeKey { seed: self.base, id, attempt: 0 };
                let scene = draw_scene(
                    task,
                    object,
                    colour,
                    p.distractors,
                    &mut key.stream(Purpose::Scene),
                );
                let config = RunConfig {
                    resolution: self.nets.resolution,
                    condition,
                    ..RunConfig::default()
                };
                let (success, decisions) =
                    self.nets.episode(&scene, &key, &config, Some(sampler))?;
                Ok((if success { 1.0 } else { 0.0 }, decisions))
            })
            .collect()
    }
}

impl Training<StageError> for Run<'_> {
    type Row = LogRow;
    type State = Vec<u8>;

    fn iteration(&self) -> u64 {
        self.state.iteration
    }

    fn step(&mut self) -> Result<LogRow, StageError> {
        let episodes = self.episodes()?;
        let s = &mut self.state;
        let g = s.sampler.policy_gradient(&episodes, s.baseline);
        for (w, d) in s.sampler.weights.iter_mut().zip(g) {
            *w = (*w as f64 + self.params.lr * d) as f32;
        }
        let n = episodes.len() as f64;
        let reward = episodes.iter().map(|e| e.0).sum::<f64>() / n;
        let frames: usize = episodes.iter().map(|e| e.1.len()).sum();
        let sampled = episodes.iter().flat_map(|e| &e.1).filter(|d| d.sampled).count();
        let decay = self.params.baseline_decay;
        s.baseline = decay * s.baseline + (1.0 - decay) * reward;
        s.iteration += 1;
        Ok(LogRow {
            iteration: s.iteration,
            reward,
            sampled: sampled as f64 / frames.max(1) as f64,
            baseline: s.baseline,
        })
    }

    fn describe(&self, r: &LogRow) -> String {
        format!("it {} reward {:.3} sampled {:.3}", r.iteration, r.reward, r.sampled)
    }

    fn save(&self) -> Result<Vec<u8>, StageError> {
        self.state.to_bytes().map_err(StageError::other)
    }

    fn decode(&self, bytes: &[u8]) -> Result<Vec<u8>, String> {
        checkpoint_state(bytes, FORMAT)
    }

    fn state_iteration(state: &Vec<u8>) -> u64 {
        checkpoint_iteration(state, FORMAT)
    }

    fn restore(&mut self, state: Vec<u8>) -> Result<(), String> {
        *self.state = SamplerState::from_bytes(&state).map_err(|e| e.to_string())?;
        Ok(())
    }

    fn encode_log(&self, rows: &[LogRow]) -> Result<Vec<u8>, StageError> {
        log_to_parquet(log_table(rows))
    }

    fn decode_log(&self, bytes: &[u8]) -> Result<Vec<LogRow>, String> {
        let t = log_from_parquet(bytes)?;
        if t.schema().fields() != log_table(&[]).map_err(|e| e.to_string())?.schema().fields() {
            return Err("its log has other columns".into());
        }
        let it = t.column(0).as_primitive::<UInt64Type>();
        let f = |k: usize| t.column(k).as_primitive::<Float64Type>();
        let (reward, sampled, baseline) = (f(1), f(2), f(3));
        Ok((0..t.num_rows())
            .map(|i| LogRow {
                iteration: it.value(i),
                reward: reward.value(i),
                sampled: sampled.value(i),
                baseline: baseline.value(i),
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::visuomotor::testing::{pipeline, run};
    use serde_json::json;

    fn motor(latents: &Artifact, demos: &Artifact) -> Artifact {
        run(
            "train_motor",
            json!({"layers": 1, "hidden": 8, "components": 3, "window": 6, "iterations": 2, "batch_size": 2}),
            vec![("latents", latents.clone()), ("demos", demos.clone())],
        )
        .unwrap()
        .remove("checkpoint")
        .unwrap()
    }

    fn bytes(a: &Artifact) -> Vec<u8> {
        match a {
            Artifact::File(b) => b.clone(),
            other => panic!("not a file: {other:?}"),
        }
    }

    #[test]
    fn the_sampler_trains_resumes_to_the_same_bytes_and_acts_in_evaluation() {
        let (demos, vaegan, latents) = pipeline();
        let motor = motor(&latents, &demos);
        let params = |iterations: u64| {
            json!({"iterations": iterations, "episodes": 2, "initial": 0.5, "tasks": ["pick"],
                "objects": ["box"], "conditions": ["physical", "benign"]})
        };
        let inputs = |resume: Option<Artifact>| {
            let mut v = vec![("encoder", vaegan.clone()), ("motor", motor.clone())];
            v.extend(resume.map(|r| ("resume", r)));
            v
        };
        let whole = run("train_rl_sampler", params(2), inputs(None)).unwrap();
        let log = match &whole["log"] {
            Artifact::Table(t) => t.clone(),
            other => panic!("{other:?}"),
        };
        assert_eq!(log.num_rows(), 2);
        let sampled = log.column(2).as_primitive::<Float64Type>();
        // With p = 0.5 at first, about half the frames of 2 episodes are sampled.
        assert!((0.25..0.75).contains(&sampled.value(0)), "{:?}", sampled.value(0));
        let state = SamplerState::from_bytes(&bytes(&whole["checkpoint"])).unwrap();
        assert_eq!(state.iteration, 2);
        let half = run("train_rl_sampler", params(1), inputs(None)).unwrap();
        let resumed =
            run("train_rl_sampler", params(1), inputs(Some(half["checkpoint"].clone()))).unwrap();
        assert_eq!(bytes(&resumed["checkpoint"]), bytes(&whole["checkpoint"]));
        // The same run on one thread and on two.
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let single = one.install(|| run("train_rl_sampler", params(2), inputs(None)).unwrap());
        assert_eq!(bytes(&single["checkpoint"]), bytes(&whole["checkpoint"]));
        // Evaluation with the sampler: it runs, and the expert refuses one.
        let eval = json!({"conditions": ["physical"], "episodes": 2, "tasks": ["pick"], "objects": ["box"]});
        let mut with = inputs(None);
        with.push(("sampler", whole["checkpoint"].clone()));
        let out = run("evaluate_policy", eval.clone(), with).unwrap();
        assert!(matches!(&out["success"], Artifact::Table(t) if t.num_rows() == 2));
        let e = run(
            "evaluate_policy",
            json!({"policy": "expert", "episodes": 1, "resolution": 32}),
            vec![("sampler", whole["checkpoint"].clone())],
        )
        .unwrap_err();
        assert!(e.to_string().contains("sampler"), "{e}");
        // A motor checkpoint where the sampler's belongs.
        let mut wrong = inputs(None);
        wrong.push(("sampler", motor.clone()));
        let e = run("evaluate_policy", eval, wrong).unwrap_err();
        assert!(e.to_string().contains("not an RL sampler"), "{e}");
        let e =
            TrainRlSampler::validate(&TrainRlSamplerParams { initial: 1.0, ..Default::default() });
        assert_eq!(e.unwrap_err().path, "initial");
    }
}
