//! The world of one episode: push_sim's physics (rapier2d, table friction, walls, the pusher
//! disc) with the arm of [`super::arm`], a lift channel and a parallel gripper.
//!
//! - Between two frames the joints move linearly from their values to the commanded ones over
//!   the physics steps (revolute joints at most [`MAX_TURN`] a frame, the lift [`MAX_LIFT`]).
//! - The closed gripper low over the table is push_sim's pusher disc at the end effector: it
//!   pushes objects (and is never switched on where it would overlap one).
//! - Grasping: while the gripper is low (z ≤ [`Z_REACH`]) and closing, an object is caught when
//!   the finger gap passes its width across the gripper with its center within [`CAPTURE`] of
//!   the gripper's center; it leaves the table (no collisions) and follows the gripper
//!   kinematically, its height the gripper's above grasping height. It is let go when the
//!   fingers open past its width, or knocked out ([`PickWorld::knock`]).
//! - A released object falls back at [`FALL_SPEED`], keeping its horizontal velocity; it lands
//!   where it fits (beside an object it would overlap) and slides to rest by table friction.

use video::sim::scene::Convex;
use video::sim::world::{Pose3, World};
use video::sim::{FPS, TABLE_HALF};

use super::arm::{self, EePose, Joints};
use super::objects::extent;
use super::task::Scene;

/// Largest change of a revolute joint in a frame (rad).
pub const MAX_TURN: f32 = 0.35;
/// Largest change of the lift in a frame (m).
pub const MAX_LIFT: f32 = 0.06;
/// The gripper grasps only below this height (m).
pub const Z_REACH: f32 = 0.045;
/// The closed gripper pushes below this height (m).
pub const Z_CONTACT: f32 = 0.04;
/// Gripper height at which a held object touches the table (m).
pub const Z_HOLD: f32 = 0.03;
/// Finger gaps below this count as closed (m).
pub const CLOSED: f32 = 0.03;
/// How far from the gripper's center an object's center may be to be caught (m).
pub const CAPTURE: f32 = 0.025;
/// Speed of a falling object (m/s).
pub const FALL_SPEED: f32 = 1.0;

/// What the gripper holds.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Held {
    index: usize,
    /// The object's position in the gripper's frame (m) and angle relative to the gripper.
    offset: [f32; 2],
    angle: f32,
    /// Its width across the gripper (the finger gap while holding it).
    width: f32,
}

/// The world of one episode.
pub struct PickWorld {
    physics: World,
    parts: Vec<Vec<Convex>>,
    joints: Joints,
    held: Option<Held>,
    /// Height above the table of each object (0 on the table).
    heights: Vec<f32>,
    /// Horizontal velocity of each falling object.
    falling: Vec<Option<[f32; 3]>>,
    substeps: usize,
    dt: f32,
}

impl PickWorld {
    /// The world of a scene with `substeps` physics steps a frame.
    pub fn new(scene: &Scene, substeps: usize) -> Self {
        let substeps = substeps.max(1);
        let dt = 1.0 / (FPS as f32 * substeps as f32);
        let specs: Vec<_> = scene.items.iter().map(|i| i.spec.clone()).collect();
        let joints = arm::clamp(&scene.start);
        let ee = arm::end_effector(&joints);
        let physics = World::new(&specs, [ee.x, ee.y], dt);
        let n = specs.len();
        Self {
            physics,
            parts: specs.into_iter().map(|s| s.parts).collect(),
            joints,
            held: None,
            heights: vec![0.0; n],
            falling: vec![None; n],
            substeps,
            dt,
        }
    }

    /// push_sim's physics world (object poses, contacts, penetration).
    pub fn physics(&self) -> &World {
        &self.physics
    }

    pub fn len(&self) -> usize {
        self.parts.len()
    }

    pub fn is_empty(&self) -> bool {
        self.parts.is_empty()
    }

    pub fn pose(&self, i: usize) -> Pose3 {
        self.physics.pose(i)
    }

    /// Height of object `i` above the table (m).
    pub fn height(&self, i: usize) -> f32 {
        self.heights[i]
    }

    /// The object the gripper holds.
    pub fn held(&self) -> Option<usize> {
        self.held.map(|h| h.index)
    }

    /// Whether object `i` is falling back to the table.
    pub fn is_falling(&self, i: usize) -> bool {
        self.falling[i].is_some()
    }

    pub fn parts(&self, i: usize) -> &[Convex] {
        &self.parts[i]
    }

    /// The arm's joints now.
    pub fn joints(&self) -> Joints {
        self.joints
    }

    pub fn end_effector(&self) -> EePose {
        arm::end_effector(&self.joints)
    }

    /// The drawn finger gap: the commanded one, or the held object's width.
    pub fn finger_gap(&self) -> f32 {
        match self.held {
            Some(h) => h.width.max(self.joints[6]),
            None => self.joints[6],
        }
    }

    /// Width of object `i` across a gripper of yaw `yaw` (its fingers close along yaw + π/2).
    pub fn width_across(&self, i: usize, yaw: f32) -> f32 {
        let rel = yaw + std::f32::consts::FRAC_PI_2 - self.pose(i)[2];
        extent(&self.parts[i], [libm::cosf(rel), libm::sinf(rel)])
    }

    /// Moves the arm to `target` over one frame (see the module's rules).
    pub fn step(&mut self, target: &Joints) {
        let mut to = arm::clamp(target);
        for (v, now) in to.iter_mut().zip(self.joints).take(5) {
            *v = now + (*v - now).clamp(-MAX_TURN, MAX_TURN);
        }
        to[5] = self.joints[5] + (to[5] - self.joints[5]).clamp(-MAX_LIFT, MAX_LIFT);
        let from = self.joints;
        for s in 1..=self.substeps {
            let f = s as f32 / self.substeps as f32;
            let q: Joints = if s == self.substeps {
                to
            } else {
                std::array::from_fn(|k| from[k] + (to[k] - from[k]) * f)
            };
            self.substep(&q);
        }
    }

    fn substep(&mut self, q: &Joints) {
        let (gap_before, ee) = (self.joints[6], arm::end_effector(q));
        let (z, gap) = (q[5], q[6]);
        self.joints = *q;
        if let Some(h) = self.held {
            if gap > h.width + 0.005 {
                self.release(h.index, [0.0; 3]);
            }
        } else if z <= Z_REACH && gap < gap_before {
            self.try_grasp(ee, gap_before, gap);
        }
        let down = self.held.is_none() && gap < CLOSED && z <= Z_CONTACT;
        let lim = TABLE_HALF - 0.03;
        self.physics.step([ee.x.clamp(-lim, lim), ee.y.clamp(-lim, lim)], down);
        if let Some(h) = self.held {
            let (c, s) = (libm::cosf(ee.yaw), libm::sinf(ee.yaw));
            let [ox, oy] = h.offset;
            let pose = [ee.x + c * ox - s * oy, ee.y + s * ox + c * oy, ee.yaw + h.angle];
            self.physics.carry(h.index, pose);
            self.heights[h.index] = (z - Z_HOLD).max(0.0);
        }
        self.fall();
    }

    fn try_grasp(&mut self, ee: EePose, gap_before: f32, gap: f32) {
        let mut best: Option<(f32, usize, f32)> = None;
        for i in 0..self.len() {
            if !self.physics.on_table(i) {
                continue;
            }
            let p = self.pose(i);
            let d = (p[0] - ee.x).hypot(p[1] - ee.y);
            let width = self.width_across(i, ee.yaw);
            let caught = d <= CAPTURE && width < gap_before && width >= gap;
            if caught && best.is_none_or(|b| d < b.0) {
                best = Some((d, i, width));
            }
        }
        let Some((_, i, width)) = best else { return };
        let p = self.pose(i);
        let (c, s) = (libm::cosf(ee.yaw), libm::sinf(ee.yaw));
        let (dx, dy) = (p[0] - ee.x, p[1] - ee.y);
        let offset = [c * dx + s * dy, -s * dx + c * dy];
        self.physics.lift(i);
        self.held = Some(Held { index: i, offset, angle: p[2] - ee.yaw, width });
    }

    /// Lets go of object `i`, which falls back moving with `velocity`.
    fn release(&mut self, i: usize, velocity: [f32; 3]) {
        self.held = None;
        if self.heights[i] <= 0.0 {
            self.land(i, velocity);
        } else {
            self.falling[i] = Some(velocity);
        }
    }

    /// Knocks the held object out of the gripper with `velocity`; false when nothing is held.
    pub fn knock(&mut self, velocity: [f32; 3]) -> bool {
        match self.held {
            Some(h) => {
                self.release(h.index, velocity);
                true
            }
            None => false,
        }
    }

    /// Shoves object `i` lying on the table: it slides off with `velocity` (a disturbance).
    pub fn shove(&mut self, i: usize, velocity: [f32; 3]) {
        if self.physics.on_table(i) {
            self.physics.place(i, velocity);
        }
    }

    fn fall(&mut self) {
        for i in 0..self.len() {
            let Some(v) = self.falling[i] else { continue };
            let p = self.pose(i);
            let lim = TABLE_HALF - self.physics_reach(i);
            let moved = [
                (p[0] + v[0] * self.dt).clamp(-lim, lim),
                (p[1] + v[1] * self.dt).clamp(-lim, lim),
                p[2] + v[2] * self.dt,
            ];
            self.physics.carry(i, moved);
            self.heights[i] = (self.heights[i] - FALL_SPEED * self.dt).max(0.0);
            if self.heights[i] <= 0.0 {
                self.falling[i] = None;
                self.land(i, v);
            }
        }
    }

    fn physics_reach(&self, i: usize) -> f32 {
        self.parts[i].iter().map(Convex::reach).fold(0.0, f32::max)
    }

    /// Puts object `i` down where it is, or at the nearest spot (rings of 1 cm, 16 directions)
    /// where it overlaps nothing.
    fn land(&mut self, i: usize, velocity: [f32; 3]) {
        let p = self.pose(i);
        let mut spot = p;
        'search: for ring in 0..=20 {
            let r = ring as f32 * 0.01;
            for k in 0..if ring == 0 { 1 } else { 16 } {
                let a = k as f32 * std::f32::consts::TAU / 16.0;
                let cand = [p[0] + r * libm::cosf(a), p[1] + r * libm::sinf(a), p[2]];
                if self.physics.fits(i, cand, 0.002) {
                    spot = cand;
                    break 'search;
                }
            }
        }
        self.physics.carry(i, spot);
        self.heights[i] = 0.0;
        self.physics.place(i, velocity);
    }
}
