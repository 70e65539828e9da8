//! `push_sim`: a 2-D top-down pushing simulator (`specs/video.md`, "Data").
//!
//! A sequence is a table 1 m × 1 m seen from above with 1–4 objects ([`scene`]), a two-link arm
//! from a fixed base below the near edge carrying a kinematic pusher disc ([`arm`]), rapier2d
//! physics with Coulomb table friction ([`world`]), a random pushing policy ([`policy`]) and a
//! camera that renders larger and area-downsamples, with sensor noise ([`render`]).
//!
//! Time: 10 frames a second; between two frames the pusher moves linearly to the commanded
//! pose over `substeps` physics steps of `0.1 / substeps` s. Frame `t` shows the world at time
//! `t / 10` s; its `state` is the pusher's pose then and its `action` the pose commanded for
//! frame `t + 1`, which the kinematic pusher reaches exactly (so `state[t+1] == action[t]`).
//!
//! Table frame: metres, origin at the table's center, x to the right, y away from the arm's
//! base; angles in radians counter-clockwise. Object poses are their body origin (the center of
//! the shape's bounding box) and angle.
//!
//! Determinism: every random draw of a sequence comes from its own ChaCha8 streams keyed by
//! (seed, split, sequence id) ([`rng`]); the physics of a sequence runs on one thread with
//! rapier's `enhanced-determinism` (libm math, no SIMD-width dependence); sequences run in
//! parallel and are collected in id order. The same seed gives the same bytes whatever the
//! thread count.

pub mod arm;
pub mod policy;
pub mod render;
mod rng;
pub mod scene;
pub mod world;

use policy::{Command, Policy};
use rayon::prelude::*;
use render::Renderer;
use rng::{stream, Purpose};
pub use scene::{draw_scene, Family, Scene};
use world::{Pose3, World};

/// Half the table's side (m).
pub const TABLE_HALF: f32 = 0.5;
/// The pusher's center stays in `[-PUSHER_RANGE, PUSHER_RANGE]²` (m), so that it never pins an
/// object against a wall.
pub const PUSHER_RANGE: f32 = 0.3;
/// Radius of the pusher disc (m).
pub const PUSHER_RADIUS: f32 = 0.025;
/// The arm's base (m, table frame), below the near edge of the table (outside the image).
pub const ARM_BASE: [f32; 2] = [0.0, -0.62];
/// Lengths of the upper arm and the forearm (m).
pub const ARM_LINKS: [f32; 2] = [0.55, 0.55];
/// Pusher heights (m): on the table (colliding) and lifted (not colliding).
pub const Z_DOWN: f32 = 0.02;
pub const Z_UP: f32 = 0.12;
/// Frames per second.
pub const FPS: u32 = 10;
/// The simulator's version: bump it whenever the frames for the same parameters change.
pub const VERSION: u32 = 1;

/// Which split a sequence belongs to (`specs/video.md`: push_train, push_testseen,
/// push_testnovel).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Split {
    Train,
    TestSeen,
    TestNovel,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::TestSeen, Split::TestNovel];

    /// The split's name in tables and pipelines.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::TestSeen => "test_seen",
            Split::TestNovel => "test_novel",
        }
    }
}

/// What to simulate.
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    pub split: Split,
    /// Frames per sequence.
    pub length: usize,
    /// Output image side in pixels.
    pub resolution: usize,
    /// Render at this many times the resolution, then area-downsample.
    pub supersample: usize,
    /// Objects per sequence, [min, max].
    pub objects: [u32; 2],
    /// Physics steps between two frames.
    pub substeps: usize,
    /// Sensor noise standard deviation, 8-bit levels.
    pub noise: f32,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            split: Split::Train,
            length: 30,
            resolution: 64,
            supersample: 4,
            objects: [1, 4],
            substeps: 10,
            noise: 2.0,
        }
    }
}

/// One object's ground-truth pose in a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjectPose {
    pub id: u16,
    pub x: f32,
    pub y: f32,
    pub theta: f32,
}

/// One frame of a sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// `resolution² · 3` bytes, RGB, row-major HWC (see [`render`] for the pixel convention).
    pub image: Vec<u8>,
    /// End-effector x, y, z (m), pitch and yaw (rad).
    pub state: [f32; 5],
    /// The commanded pose of the next frame, in the state's space.
    pub action: [f32; 5],
    pub objects: Vec<ObjectPose>,
}

/// One physics step, for observers (the simulator's tests).
pub struct Substep<'a> {
    pub world: &'a World,
    /// Poses and velocities of the objects before the step.
    pub before: &'a [(Pose3, [f32; 3])],
}

/// Simulates sequence `seq_id`.
pub fn simulate(config: &SimConfig, seed: u64, seq_id: u32) -> Vec<Frame> {
    run(config, seed, seq_id, None)
}

/// Simulates sequence `seq_id`, calling `observe` after every physics step (the frames are
/// those of [`simulate`]).
pub fn simulate_observed(
    config: &SimConfig,
    seed: u64,
    seq_id: u32,
    observe: &mut dyn FnMut(&Substep),
) -> Vec<Frame> {
    run(config, seed, seq_id, Some(observe))
}

fn run(
    config: &SimConfig,
    seed: u64,
    seq_id: u32,
    mut observe: Option<&mut dyn FnMut(&Substep)>,
) -> Vec<Frame> {
    let split = config.split;
    let mut scene_rng = stream(seed, split, seq_id, Purpose::Scene);
    let mut policy_rng = stream(seed, split, seq_id, Purpose::Policy);
    let mut noise_rng = stream(seed, split, seq_id, Purpose::Noise);
    let scene = draw_scene(split, config.objects, &mut scene_rng);
    let start = {
        use rand::Rng;
        let r = PUSHER_RANGE;
        [policy_rng.random_range(-r..r), policy_rng.random_range(-r..r)]
    };
    let substeps = config.substeps.max(1);
    let dt = 1.0 / (FPS as f32 * substeps as f32);
    let mut world = World::new(&scene.objects, start, dt);
    let mut renderer =
        Renderer::new(&scene.table, config.resolution, config.supersample.max(1), config.noise);
    let mut policy = Policy::new(policy_rng);
    let mut now = Command { at: start, z: Z_UP };
    let mut frames = Vec::with_capacity(config.length);
    let mut poses: Vec<Pose3> = Vec::with_capacity(world.len());
    for t in 0..config.length {
        poses.clear();
        poses.extend((0..world.len()).map(|i| world.pose(i)));
        let image = renderer.frame(&scene.objects, &poses, now.at, now.z, &mut noise_rng);
        let next = policy.next(now, &world);
        let objects = poses
            .iter()
            .enumerate()
            .map(|(i, p)| ObjectPose { id: i as u16, x: p[0], y: p[1], theta: p[2] })
            .collect();
        frames.push(Frame {
            image,
            state: arm::state(now.at, now.z),
            action: arm::state(next.at, next.z),
            objects,
        });
        if t + 1 < config.length {
            let down = now.z <= Z_DOWN && next.z <= Z_DOWN;
            for k in 1..=substeps {
                let f = k as f32 / substeps as f32;
                let to = if k == substeps {
                    next.at
                } else {
                    [
                        now.at[0] + (next.at[0] - now.at[0]) * f,
                        now.at[1] + (next.at[1] - now.at[1]) * f,
                    ]
                };
                match observe.as_mut() {
                    None => world.step(to, down),
                    Some(f) => {
                        let before: Vec<(Pose3, [f32; 3])> =
                            (0..world.len()).map(|i| (world.pose(i), world.velocity(i))).collect();
                        world.step(to, down);
                        f(&Substep { world: &world, before: &before });
                    }
                }
            }
        }
        now = next;
    }
    frames
}

/// Simulates sequences `ids` in parallel (rayon), in id order.
pub fn simulate_many(config: &SimConfig, seed: u64, ids: &[u32]) -> Vec<Vec<Frame>> {
    ids.par_iter().map(|&id| simulate(config, seed, id)).collect()
}
