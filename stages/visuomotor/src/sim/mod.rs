//! `pick_sim` (`specs/visuomotor.md`, "Data"): push_sim's 2-D table with a gripper and a lift,
//! text-commanded pick and push tasks, a scripted expert whose runs are the demonstrations, and
//! the closed-loop runner a learned policy is evaluated in.
//!
//! - [`objects`]: the six objects and five colors; [`task`]: commands and scenes.
//! - [`arm`]: the five-link planar arm, its kinematics and the seven joint values.
//! - [`world`]: push_sim's physics plus grasping, carrying and dropping.
//! - [`expert`]: the scripted expert; [`runner`]: the closed loop, conditions and success.
//! - [`render`]: the camera (push_sim's renderer); [`attention`]: the teacher's segmentation
//!   and the task-focused masked frame.
//!
//! Determinism: every draw of a demonstration comes from its own ChaCha8 streams keyed by
//! (seed, demo id, attempt) ([`rng`]); its physics runs on one thread (rapier's
//! enhanced-determinism, libm math); demonstrations run in parallel and are collected in id
//! order, so the same seed gives the same bytes whatever the thread count.

pub mod arm;
pub mod attention;
pub mod expert;
pub mod objects;
pub mod render;
pub mod rng;
pub mod runner;
pub mod task;
pub mod world;

use rand::Rng;
use rayon::prelude::*;

use expert::Expert;
use objects::{Color, ObjectKind};
use rng::{EpisodeKey, Purpose};
use runner::{run_episode, Condition, RunConfig, Step};
use task::{draw_scene, Task, TaskKind};

/// The simulator's version: bump it whenever the demonstrations for the same parameters change.
pub const VERSION: u32 = 1;
/// Frames of a demonstration (10 a second).
pub const DEMO_LENGTH: usize = 40;
/// The gripper's travel height and the height a pick lifts to (m).
pub const Z_TRAVEL: f32 = 0.10;
pub const Z_LIFT: f32 = 0.16;
/// Pick success: the target held at least this high (m) for this many frames in a row.
pub const LIFT_SUCCESS: f32 = 0.06;
pub const HOLD_FRAMES: usize = 4;
/// Push success: the target moved at least this far (m) in the commanded direction.
pub const PUSH_SUCCESS: f32 = 0.08;
/// The room a scene leaves for a push (m).
pub const PUSH_TRAVEL: f32 = 0.12;
/// A demonstration the expert failed is drawn again, up to this many times.
pub const MAX_ATTEMPTS: u32 = 8;

/// What to simulate.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoConfig {
    pub resolution: usize,
    pub supersample: usize,
    pub noise: f32,
    pub substeps: usize,
    /// Distractors per scene, [min, max].
    pub distractors: [u32; 2],
    /// Fraction of demonstrations with a physical disturbance the expert recovers from.
    pub disturbed: f32,
}

impl Default for DemoConfig {
    fn default() -> Self {
        Self {
            resolution: 64,
            supersample: 4,
            noise: 2.0,
            substeps: 10,
            distractors: [1, 3],
            disturbed: 0.0,
        }
    }
}

/// Which demonstration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DemoSpec {
    pub id: u32,
    pub task: TaskKind,
    pub object: ObjectKind,
    pub color: Color,
}

/// One demonstration.
#[derive(Clone, Debug, PartialEq)]
pub struct Demo {
    pub spec: DemoSpec,
    pub task: Task,
    pub command: String,
    /// `Benign` or `Physical`.
    pub condition: Condition,
    /// Whether the expert succeeded (it did unless all [`MAX_ATTEMPTS`] failed).
    pub success: bool,
    pub attempts: u32,
    pub steps: Vec<Step>,
}

/// The demonstrations to make: `per_pair` of every task × object × color, ids in that order.
pub fn demo_specs(
    tasks: &[TaskKind],
    objects: &[ObjectKind],
    colors: &[Color],
    per_pair: u32,
) -> Vec<DemoSpec> {
    let mut out = Vec::new();
    for &task in tasks {
        for &object in objects {
            for &color in colors {
                for _ in 0..per_pair {
                    out.push(DemoSpec { id: out.len() as u32, task, object, color });
                }
            }
        }
    }
    out
}

/// The episode settings of a demonstration.
pub fn run_config(config: &DemoConfig, condition: Condition) -> RunConfig {
    RunConfig {
        length: DEMO_LENGTH,
        resolution: config.resolution,
        supersample: config.supersample,
        noise: config.noise,
        substeps: config.substeps,
        condition,
        record: true,
    }
}

/// Demonstration `spec` under stage seed `seed`: the expert's recorded run, drawn again (next
/// attempt) while the expert fails or a physical disturbance does not happen.
pub fn demo(config: &DemoConfig, seed: u64, spec: DemoSpec) -> Demo {
    let mut last = None;
    for attempt in 0..MAX_ATTEMPTS {
        let key = EpisodeKey { seed, id: spec.id, attempt };
        let scene = draw_scene(
            spec.task,
            spec.object,
            spec.color,
            config.distractors,
            &mut key.stream(Purpose::Scene),
        );
        let disturbed = key.stream(Purpose::Condition).random::<f32>() < config.disturbed;
        let condition = if disturbed { Condition::Physical } else { Condition::Benign };
        let mut expert = Expert::new(scene.task, key.stream(Purpose::Expert));
        let outcome = run_episode(&scene, &key, &run_config(config, condition), &mut expert);
        let ok = outcome.success && (outcome.disturbed || !disturbed);
        let d = Demo {
            spec,
            task: scene.task,
            command: scene.task.command(),
            condition,
            success: outcome.success,
            attempts: attempt + 1,
            steps: outcome.steps,
        };
        if ok {
            return d;
        }
        last = Some(d);
    }
    last.expect("at least one attempt: this is a bug in visuomotor")
}

/// Demonstrations `specs` in parallel (rayon), in the order given.
pub fn demos(config: &DemoConfig, seed: u64, specs: &[DemoSpec]) -> Vec<Demo> {
    specs.par_iter().map(|&s| demo(config, seed, s)).collect()
}
