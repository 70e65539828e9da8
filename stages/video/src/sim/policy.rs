//! The random pushing policy: approach a random object (or, sometimes, a random point) with the
//! pusher lifted, lower it beside the target, sweep through it, lift, and again; sometimes a
//! sweep along random way-points instead. It commands the pusher's pose one frame ahead (the
//! action), at most [`FAST`] metres a frame lifted and a drawn push speed lowered.

use super::world::World;
use super::{PUSHER_RADIUS, PUSHER_RANGE, Z_DOWN, Z_UP};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Lifted travel per frame (m).
const FAST: f32 = 0.06;
/// The z change per frame (m).
const Z_RATE: f32 = 0.05;

/// What the policy is doing.
#[derive(Clone, Debug)]
enum Phase {
    /// Lifted, flying to `to`, then lowering there and following `path` at `speed`.
    Approach { to: [f32; 2], path: Vec<[f32; 2]>, speed: f32 },
    /// Lowered, following `path` (the next way-point first) at `speed`.
    Sweep { path: Vec<[f32; 2]>, speed: f32 },
    /// Lifting before the next plan.
    Lift,
}

/// The policy of one sequence.
pub struct Policy {
    rng: ChaCha8Rng,
    phase: Phase,
}

/// The pusher's commanded pose: position and height.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Command {
    pub at: [f32; 2],
    pub z: f32,
}

fn clamp_range(p: [f32; 2]) -> [f32; 2] {
    p.map(|v| v.clamp(-PUSHER_RANGE, PUSHER_RANGE))
}

fn toward(from: [f32; 2], to: [f32; 2], step: f32) -> ([f32; 2], bool) {
    let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
    let d = (dx * dx + dy * dy).sqrt();
    if d <= step {
        (to, true)
    } else {
        ([from[0] + dx / d * step, from[1] + dy / d * step], false)
    }
}

impl Policy {
    pub fn new(rng: ChaCha8Rng) -> Self {
        Self { rng, phase: Phase::Lift }
    }

    /// A new plan from the world as it is: a push through an object or point, or a sweep along
    /// random way-points.
    fn plan(&mut self, world: &World) -> Phase {
        let rng = &mut self.rng;
        let speed = rng.random_range(0.02f32..0.045);
        for _ in 0..30 {
            let way_points = rng.random_bool(0.2);
            let target = if !world.is_empty() && !way_points && rng.random_bool(0.85) {
                let p = world.pose(rng.random_range(0..world.len()));
                [p[0], p[1]]
            } else {
                [
                    rng.random_range(-PUSHER_RANGE..PUSHER_RANGE),
                    rng.random_range(-PUSHER_RANGE..PUSHER_RANGE),
                ]
            };
            let theta = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
            let (c, s) = (libm::cosf(theta), libm::sinf(theta));
            let back = rng.random_range(0.12f32..0.2);
            let start = [target[0] - back * c, target[1] - back * s];
            let through = rng.random_range(0.05f32..0.2);
            let mut path = vec![clamp_range([target[0] + through * c, target[1] + through * s])];
            if way_points {
                for _ in 0..rng.random_range(1..3) {
                    path.push([
                        rng.random_range(-PUSHER_RANGE..PUSHER_RANGE),
                        rng.random_range(-PUSHER_RANGE..PUSHER_RANGE),
                    ]);
                }
            }
            let inside = start.iter().all(|v| v.abs() <= PUSHER_RANGE);
            if inside && world.disc_is_free(start, PUSHER_RADIUS, 0.01) {
                return Phase::Approach { to: start, path, speed };
            }
        }
        // Nowhere to lower: fly to a random point and plan again there.
        let to = [
            rng.random_range(-PUSHER_RANGE..PUSHER_RANGE),
            rng.random_range(-PUSHER_RANGE..PUSHER_RANGE),
        ];
        Phase::Approach { to, path: Vec::new(), speed }
    }

    /// The command for the next frame, from the current command (the pusher's pose now).
    pub fn next(&mut self, now: Command, world: &World) -> Command {
        // Each pass either returns or moves to a later phase; a plan whose start is where the
        // pusher already is could cycle, so after a few passes the pusher holds still.
        for _ in 0..8 {
            match &mut self.phase {
                Phase::Lift => {
                    if now.z < Z_UP {
                        return Command { at: now.at, z: (now.z + Z_RATE).min(Z_UP) };
                    }
                    self.phase = self.plan(world);
                }
                Phase::Approach { to, path, speed } => {
                    if now.at != *to {
                        if now.z < Z_UP {
                            return Command { at: now.at, z: (now.z + Z_RATE).min(Z_UP) };
                        }
                        let (at, _) = toward(now.at, *to, FAST);
                        return Command { at, z: Z_UP };
                    }
                    if path.is_empty() {
                        self.phase = Phase::Lift;
                        continue;
                    }
                    if now.z > Z_DOWN {
                        // Lower only onto a free spot; if an object moved there, plan again.
                        if !world.disc_is_free(now.at, PUSHER_RADIUS, 0.005) {
                            self.phase = Phase::Lift;
                            continue;
                        }
                        return Command { at: now.at, z: (now.z - Z_RATE).max(Z_DOWN) };
                    }
                    self.phase = Phase::Sweep { path: std::mem::take(path), speed: *speed };
                }
                Phase::Sweep { path, speed } => {
                    let Some(&next) = path.first() else {
                        self.phase = Phase::Lift;
                        continue;
                    };
                    let (at, arrived) = toward(now.at, next, *speed);
                    if arrived {
                        path.remove(0);
                    }
                    return Command { at, z: Z_DOWN };
                }
            }
        }
        now
    }
}
