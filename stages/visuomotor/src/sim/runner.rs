//! The closed-loop runner: a policy (frame and command → the next seven joint targets) drives
//! the arm in the world, frame by frame, under a condition, and the task's success predicate
//! is checked. The scripted expert and a learned policy run through the same loop; the
//! demonstrations are the expert's runs, recorded.
//!
//! Frame `t` shows the world at time `t / 10` s, with the arm at the joints recorded for it;
//! the policy's answer at `t` is where the arm goes for frame `t + 1`.
//!
//! Success: pick — the target held at least [`LIFT_SUCCESS`] above the table for
//! [`HOLD_FRAMES`] frames in a row; push — at the last frame the target lies on the table
//! moved at least [`PUSH_SUCCESS`] from its start in the commanded direction along x.
//!
//! Conditions: benign; physical — a pick's target is knocked out of the gripper (it falls and
//! slides 4–10 cm away) the first time it is lifted 3 cm, a push's target is shoved sideways
//! and a little back (6–15 cm) once it has moved 3.5 cm; visual — a distractor sliding across the table or a gray
//! occluder over part of it, for part of the episode (the physics is unchanged).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use video::sim::world::Pose3;

use super::arm::Joints;
use super::attention::{segmentation, CELLS};
use super::objects::{Color, Item, ObjectKind};
use super::render::{Overlay, PickRenderer};
use super::rng::{EpisodeKey, Purpose};
use super::task::{Scene, Task};
use super::world::PickWorld;
use super::{HOLD_FRAMES, LIFT_SUCCESS, PUSH_SUCCESS};

/// What a policy sees at each frame.
pub struct Observation<'a> {
    pub t: usize,
    /// The frame, `resolution²·3` bytes.
    pub image: &'a [u8],
    /// The text command.
    pub command: &'a str,
    /// The arm's joints in this frame.
    pub joints: Joints,
    /// The true world state: for the scripted expert only (a learned policy must not read it).
    pub world: &'a PickWorld,
}

/// A controller in the loop.
pub trait Policy {
    /// The joints the arm should reach at the next frame.
    fn act(&mut self, obs: &Observation) -> Joints;
}

/// The evaluation conditions of the spec.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Condition {
    Benign,
    Physical,
    Visual,
}

impl Condition {
    pub const ALL: [Condition; 3] = [Condition::Benign, Condition::Physical, Condition::Visual];

    pub fn name(self) -> &'static str {
        match self {
            Condition::Benign => "benign",
            Condition::Physical => "physical",
            Condition::Visual => "visual",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }
}

/// How an episode runs.
#[derive(Clone, Debug, PartialEq)]
pub struct RunConfig {
    /// Frames in the episode.
    pub length: usize,
    pub resolution: usize,
    pub supersample: usize,
    /// Sensor noise, 8-bit levels.
    pub noise: f32,
    /// Physics steps a frame.
    pub substeps: usize,
    pub condition: Condition,
    /// Keep every frame's image, joints and attention in the outcome.
    pub record: bool,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            length: super::DEMO_LENGTH,
            resolution: 64,
            supersample: 4,
            noise: 2.0,
            substeps: 10,
            condition: Condition::Benign,
            record: false,
        }
    }
}

/// One recorded frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    pub image: Vec<u8>,
    pub joints: Joints,
    pub attention: [u8; CELLS],
}

/// How an episode went.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    pub success: bool,
    /// Whether the condition's disturbance happened (a physical one needs its trigger).
    pub disturbed: bool,
    /// The target's pose at the last frame.
    pub target: Pose3,
    pub steps: Vec<Step>,
}

/// Tracks the success predicate frame by frame.
struct Judge {
    task: Task,
    x0: f32,
    held_frames: usize,
    picked: bool,
}

impl Judge {
    fn see(&mut self, world: &PickWorld) {
        let up = world.held() == Some(0) && world.height(0) >= LIFT_SUCCESS;
        self.held_frames = if up { self.held_frames + 1 } else { 0 };
        self.picked |= self.held_frames >= HOLD_FRAMES;
    }

    fn success(&self, world: &PickWorld) -> bool {
        match self.task {
            Task::Pick { .. } => self.picked,
            Task::Push { direction, .. } => {
                let on_table = world.physics().on_table(0) && !world.is_falling(0);
                on_table && (world.pose(0)[0] - self.x0) * direction.sign() >= PUSH_SUCCESS
            }
        }
    }
}

/// A physical disturbance waiting for its trigger.
struct Physical {
    rng: ChaCha8Rng,
    done: bool,
}

impl Physical {
    fn act(&mut self, task: &Task, world: &mut PickWorld, x0: f32) {
        if self.done {
            return;
        }
        let rng = &mut self.rng;
        match task {
            Task::Pick { .. } => {
                if world.held() == Some(0) && world.height(0) >= 0.03 {
                    let a = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
                    let v = rng.random_range(0.5..0.8);
                    let spin = rng.random_range(-3.0..3.0);
                    self.done = world.knock([v * libm::cosf(a), v * libm::sinf(a), spin]);
                }
            }
            Task::Push { direction, .. } => {
                let p = world.pose(0);
                if (p[0] - x0) * direction.sign() >= 0.035 && world.physics().on_table(0) {
                    // Sideways, toward the middle of the table when near an edge.
                    let side = if p[1].abs() > 0.12 {
                        -p[1].signum()
                    } else if rng.random_bool(0.5) {
                        1.0
                    } else {
                        -1.0
                    };
                    let v = rng.random_range(0.85..1.1);
                    let back = -direction.sign() * rng.random_range(0.1..0.4);
                    world.shove(0, [back, side * v, rng.random_range(-2.0..2.0)]);
                    self.done = true;
                }
            }
        }
    }
}

/// The overlays of a visual disturbance at frame `t`.
struct Visual {
    from: usize,
    frames: usize,
    kind: VisualKind,
}

enum VisualKind {
    Distractor { item: Item, a: [f32; 2], b: [f32; 2] },
    Occluder { center: [f32; 2], half: [f32; 2], angle: f32 },
}

impl Visual {
    fn draw(scene: &Scene, rng: &mut ChaCha8Rng) -> Self {
        let from = rng.random_range(3..12);
        let frames = rng.random_range(12..24);
        let kind = if rng.random_bool(0.5) {
            let target = (scene.task.object(), scene.task.color());
            let (o, c) = loop {
                let o = ObjectKind::ALL[rng.random_range(0..ObjectKind::ALL.len())];
                let c = Color::ALL[rng.random_range(0..Color::ALL.len())];
                if (o, c) != target {
                    break (o, c);
                }
            };
            let item = Item::draw(o, c, [0.0; 3], rng);
            let y = rng.random_range(-0.3..0.3);
            let dir = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            VisualKind::Distractor {
                item,
                a: [-0.45 * dir, y],
                b: [0.45 * dir, y + rng.random_range(-0.1..0.1)],
            }
        } else {
            let center = [rng.random_range(-0.25..0.25), rng.random_range(-0.25..0.25)];
            let half = [rng.random_range(0.08..0.14), rng.random_range(0.05..0.1)];
            VisualKind::Occluder {
                center,
                half,
                angle: rng.random_range(0.0..std::f32::consts::PI),
            }
        };
        Self { from, frames, kind }
    }

    fn overlays(&self, t: usize) -> Vec<Overlay> {
        if t < self.from || t >= self.from + self.frames {
            return Vec::new();
        }
        let f = (t - self.from) as f32 / self.frames as f32;
        match &self.kind {
            VisualKind::Distractor { item, a, b } => vec![Overlay::Object {
                item: item.clone(),
                pose: [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, 3.0 * f],
            }],
            VisualKind::Occluder { center, half, angle } => vec![Overlay::Occluder {
                center: *center,
                half: *half,
                angle: *angle,
                color: [118, 118, 122],
            }],
        }
    }
}

/// Runs one episode of `scene` under `config`, its noise and disturbances drawn from `key`'s
/// streams, with `policy` in the loop.
pub fn run_episode(
    scene: &Scene,
    key: &EpisodeKey,
    config: &RunConfig,
    policy: &mut dyn Policy,
) -> Outcome {
    let mut world = PickWorld::new(scene, config.substeps);
    let mut renderer =
        PickRenderer::new(scene, config.resolution, config.supersample, config.noise);
    let mut noise = key.stream(Purpose::Noise);
    let mut disturbance = key.stream(Purpose::Disturbance);
    let visual =
        (config.condition == Condition::Visual).then(|| Visual::draw(scene, &mut disturbance));
    let mut physical = (config.condition == Condition::Physical)
        .then(|| Physical { rng: disturbance.clone(), done: false });
    let command = scene.task.command();
    let x0 = world.pose(0)[0];
    let mut judge = Judge { task: scene.task, x0, held_frames: 0, picked: false };
    let mut steps = Vec::with_capacity(if config.record { config.length } else { 0 });
    for t in 0..config.length {
        if let Some(p) = physical.as_mut() {
            p.act(&scene.task, &mut world, x0);
        }
        judge.see(&world);
        let overlays = visual.as_ref().map(|v| v.overlays(t)).unwrap_or_default();
        let image = renderer.frame(scene, &world, &overlays, &mut noise);
        let obs = Observation {
            t,
            image: &image,
            command: &command,
            joints: world.joints(),
            world: &world,
        };
        let next = policy.act(&obs);
        if config.record {
            let attention = segmentation(scene, &world, 0);
            steps.push(Step { image, joints: world.joints(), attention });
        }
        if t + 1 < config.length {
            world.step(&next);
        }
    }
    let disturbed = match config.condition {
        Condition::Benign => false,
        Condition::Visual => true,
        Condition::Physical => physical.is_some_and(|p| p.done),
    };
    Outcome { success: judge.success(&world), disturbed, target: world.pose(0), steps }
}

/// Replays fixed joints, whatever it sees (the open-loop baseline of the tests).
pub struct Replay {
    pub joints: Vec<Joints>,
}

impl Policy for Replay {
    fn act(&mut self, obs: &Observation) -> Joints {
        let k = (obs.t + 1).min(self.joints.len().saturating_sub(1));
        self.joints.get(k).copied().unwrap_or(obs.joints)
    }
}
