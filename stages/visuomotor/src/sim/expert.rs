//! The scripted expert: a closed-loop state machine over the true world state (privileged, as a
//! teleoperator sees the scene) that commands joints through inverse kinematics.
//!
//! - Pick: approach above the target with the gripper open, aligning its yaw across the
//!   object's narrow axis → descend → close → lift → hold. A grasp that missed, or an object
//!   knocked out of the gripper, sends it back to the approach.
//! - Push: approach behind the target (on the side away from the commanded direction) with the
//!   gripper closed → lower → push along ±x, steering onto the object's center line, until it
//!   has moved the goal distance → lift and hold. Losing the object sends it back.
//!
//! Noise: the speeds, a few millimetres of aim at each approach, a jitter of the path and of
//! the push goal, all from the episode's expert stream, so that no two demonstrations are alike.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use video::sim::PUSHER_RADIUS;

use super::arm::{self, EePose, Joints, GRIP_OPEN};
use super::runner::{Observation, Policy};
use super::task::Task;
use super::world::{PickWorld, Z_HOLD};
use super::{PUSH_SUCCESS, Z_LIFT, Z_TRAVEL};

/// The lift's speed (m a frame) and the gripper's yaw rate (rad a frame).
const Z_RATE: f32 = 0.04;
const YAW_RATE: f32 = 0.28;
/// The push height.
const Z_PUSH: f32 = arm::Z_MIN;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    Approach,
    Descend,
    Close { frames: u32 },
    Lift,
    Lower,
    Push,
    Retreat,
    Hold,
}

/// The expert of one episode.
pub struct Expert {
    rng: ChaCha8Rng,
    task: Task,
    phase: Phase,
    /// Travel speed lifted and pushing speed (m a frame).
    speed: f32,
    push_speed: f32,
    /// Where it aims relative to the object's center (m), drawn at each approach.
    aim: [f32; 2],
    /// The push's goal displacement (m) and the target's x at the start.
    goal: f32,
    x0: Option<f32>,
}

impl Expert {
    pub fn new(task: Task, mut rng: ChaCha8Rng) -> Self {
        let speed = rng.random_range(0.055..0.075);
        let push_speed = rng.random_range(0.02..0.028);
        let goal = PUSH_SUCCESS + rng.random_range(0.025..0.035);
        let mut e = Self {
            rng,
            task,
            phase: Phase::Approach,
            speed,
            push_speed,
            aim: [0.0; 2],
            goal,
            x0: None,
        };
        e.draw_aim();
        e
    }

    fn draw_aim(&mut self) {
        self.aim = [self.rng.random_range(-0.003..0.003), self.rng.random_range(-0.003..0.003)];
    }

    /// The gripper yaw that closes across the target's narrow axis, nearest the current yaw.
    fn grasp_yaw(&self, world: &PickWorld, now: f32) -> f32 {
        let theta = world.pose(0)[2];
        let pi = std::f32::consts::PI;
        if self.task.object().is_round() {
            return now.clamp(0.2, pi - 0.2);
        }
        // Candidates θ + kπ within the comfortable range [0, π]; the nearest to the current.
        let base = theta - pi * libm::floorf(theta / pi);
        [base, base - pi, base + pi]
            .into_iter()
            .filter(|a| (-0.05..=pi + 0.05).contains(a))
            .min_by(|a, b| (a - now).abs().total_cmp(&(b - now).abs()))
            .unwrap_or(base)
    }

    fn joints(&self, world: &PickWorld, x: f32, y: f32, yaw: f32, z: f32, grip: f32) -> Joints {
        arm::joints_for(EePose { x, y, yaw }, z, grip, &world.joints())
    }

    fn pick(&mut self, world: &PickWorld) -> Joints {
        let ee = world.end_effector();
        let z = world.joints()[5];
        let p = world.pose(0);
        let (tx, ty) = (p[0] + self.aim[0], p[1] + self.aim[1]);
        let holding = world.held() == Some(0);
        let err = (tx - ee.x).hypot(ty - ee.y);
        for _ in 0..4 {
            match self.phase {
                Phase::Approach => {
                    if holding {
                        self.phase = Phase::Lift;
                        continue;
                    }
                    let yaw_goal = self.grasp_yaw(world, ee.yaw);
                    let yaw = ee.yaw + (yaw_goal - ee.yaw).clamp(-YAW_RATE, YAW_RATE);
                    if z < Z_TRAVEL - 1e-3 && err > 0.02 {
                        // Rise clear of the table before flying, opening the gripper.
                        let up = (z + Z_RATE).min(Z_TRAVEL);
                        return self.joints(world, ee.x, ee.y, yaw, up, GRIP_OPEN);
                    }
                    if err < 0.004 && (yaw_goal - ee.yaw).abs() < 0.03 && !world.is_falling(0) {
                        self.phase = Phase::Descend;
                        continue;
                    }
                    let step = self.speed * self.rng.random_range(0.85..1.15);
                    let f = if err <= step { 1.0 } else { step / err };
                    let jitter = if err > 0.05 { 0.002 } else { 0.0 };
                    let x = ee.x + (tx - ee.x) * f + self.rng.random_range(-1.0..1.0) * jitter;
                    let y = ee.y + (ty - ee.y) * f + self.rng.random_range(-1.0..1.0) * jitter;
                    return self.joints(world, x, y, yaw, Z_TRAVEL.max(z - Z_RATE), GRIP_OPEN);
                }
                Phase::Descend => {
                    if err > 0.012 {
                        self.phase = Phase::Approach;
                        continue;
                    }
                    if z <= Z_HOLD + 1e-4 {
                        self.phase = Phase::Close { frames: 0 };
                        continue;
                    }
                    let down = (z - Z_RATE).max(Z_HOLD);
                    return self.joints(world, tx, ty, ee.yaw, down, GRIP_OPEN);
                }
                Phase::Close { frames } => {
                    if holding {
                        self.phase = Phase::Lift;
                        continue;
                    }
                    if frames >= 2 || world.held().is_some() {
                        // Missed (or caught the wrong one): open and try again.
                        self.draw_aim();
                        self.phase = Phase::Approach;
                        return self.joints(world, ee.x, ee.y, ee.yaw, z + Z_RATE, GRIP_OPEN);
                    }
                    self.phase = Phase::Close { frames: frames + 1 };
                    return self.joints(world, ee.x, ee.y, ee.yaw, z, 0.0);
                }
                Phase::Lift | Phase::Hold => {
                    if !holding {
                        self.draw_aim();
                        self.phase = Phase::Approach;
                        continue;
                    }
                    if z >= Z_LIFT - 1e-4 {
                        self.phase = Phase::Hold;
                    }
                    let up = (z + Z_RATE).min(Z_LIFT);
                    return self.joints(world, ee.x, ee.y, ee.yaw, up, 0.0);
                }
                _ => self.phase = Phase::Approach,
            }
        }
        world.joints()
    }

    fn push(&mut self, world: &PickWorld, s: f32) -> Joints {
        let ee = world.end_effector();
        let z = world.joints()[5];
        let p = world.pose(0);
        let x0 = *self.x0.get_or_insert(p[0]);
        let moved = (p[0] - x0) * s;
        let reach = world.parts(0).iter().map(|c| c.reach()).fold(0.0, f32::max);
        let yaw_goal = std::f32::consts::FRAC_PI_2;
        let yaw = ee.yaw + (yaw_goal - ee.yaw).clamp(-YAW_RATE, YAW_RATE);
        let start = [p[0] - s * (reach + PUSHER_RADIUS + 0.025), p[1] + self.aim[1]];
        let err = (start[0] - ee.x).hypot(start[1] - ee.y);
        for _ in 0..4 {
            match self.phase {
                Phase::Approach => {
                    if moved >= self.goal {
                        self.phase = Phase::Retreat;
                        continue;
                    }
                    if z < Z_TRAVEL - 1e-3 && err > 0.02 {
                        let up = (z + Z_RATE).min(Z_TRAVEL);
                        return self.joints(world, ee.x, ee.y, yaw, up, 0.0);
                    }
                    if err < 0.004 && !world.is_falling(0) {
                        self.phase = Phase::Lower;
                        continue;
                    }
                    let step = self.speed * self.rng.random_range(0.85..1.15);
                    let f = if err <= step { 1.0 } else { step / err };
                    let x = ee.x + (start[0] - ee.x) * f;
                    let y = ee.y + (start[1] - ee.y) * f;
                    return self.joints(world, x, y, yaw, Z_TRAVEL.max(z - Z_RATE), 0.0);
                }
                Phase::Lower => {
                    let free = world.physics().disc_is_free([ee.x, ee.y], PUSHER_RADIUS, 0.003);
                    if err > 0.012 || !free {
                        self.draw_aim();
                        self.phase = Phase::Retreat;
                        continue;
                    }
                    if z <= Z_PUSH + 1e-4 {
                        self.phase = Phase::Push;
                        continue;
                    }
                    let down = (z - Z_RATE).max(Z_PUSH);
                    return self.joints(world, start[0], start[1], yaw, down, 0.0);
                }
                Phase::Push => {
                    let ahead = (p[0] - ee.x) * s;
                    let lost = (p[1] - ee.y).abs() > 0.6 * reach
                        || ahead < 0.0
                        || ahead > reach + PUSHER_RADIUS + 0.05;
                    if moved >= self.goal || lost {
                        self.phase = Phase::Retreat;
                        continue;
                    }
                    let x = ee.x + s * self.push_speed * self.rng.random_range(0.9..1.1);
                    let y = ee.y + (p[1] - ee.y).clamp(-0.006, 0.006);
                    return self.joints(world, x, y, yaw, Z_PUSH, 0.0);
                }
                Phase::Retreat => {
                    if z >= Z_TRAVEL - 1e-3 {
                        self.phase = if moved >= self.goal { Phase::Hold } else { Phase::Approach };
                        continue;
                    }
                    let up = (z + Z_RATE).min(Z_TRAVEL);
                    return self.joints(world, ee.x, ee.y, yaw, up, 0.0);
                }
                Phase::Hold => {
                    if moved < self.goal - 0.02 {
                        self.phase = Phase::Approach;
                        continue;
                    }
                    return self.joints(world, ee.x, ee.y, yaw, Z_TRAVEL, 0.0);
                }
                _ => self.phase = Phase::Approach,
            }
        }
        world.joints()
    }
}

impl Policy for Expert {
    fn act(&mut self, obs: &Observation) -> Joints {
        match self.task {
            Task::Pick { .. } => self.pick(obs.world),
            Task::Push { direction, .. } => self.push(obs.world, direction.sign()),
        }
    }
}
