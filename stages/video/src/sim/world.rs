//! The physics of one sequence: a rapier2d world seen from above (no gravity into the table),
//! the objects as dynamic bodies of convex parts, the pusher as a kinematic disc, walls along
//! the table's edges, and Coulomb friction against the table applied after every physics step.
//!
//! Table friction: a body sliding on the table loses `μ·g·dt` of speed per step (and spins down
//! by `μ·g·r_eff/r_gyr²·dt`), clamped at zero, so an object no longer pushed decelerates
//! uniformly and stops exactly, in a fraction of a second, as it would on a real table
//! (a damping force would only slow it down exponentially).

use super::scene::{Convex, ObjectSpec};
use super::{PUSHER_RADIUS, TABLE_HALF};
use rapier2d::parry;
use rapier2d::prelude::*;

/// Standard gravity (m/s²), for the table's Coulomb friction.
const G: f32 = 9.81;

/// A body's pose: position (m) and angle (rad) in the table frame.
pub type Pose3 = [f32; 3];

/// One object in the world.
struct Body {
    handle: RigidBodyHandle,
    collider: ColliderHandle,
    /// The convex parts as parry shapes with their body-frame poses (for queries).
    parts: Vec<(Pose, SharedShape)>,
    /// Speed lost per physics step to table friction (m/s).
    dv: f32,
    /// Angular speed lost per physics step to table friction (rad/s).
    dw: f32,
}

/// The physics world of one sequence.
pub struct World {
    world: PhysicsWorld,
    bodies: Vec<Body>,
    pusher: RigidBodyHandle,
    pusher_collider: ColliderHandle,
    pusher_shape: SharedShape,
    walls: Vec<(Pose, SharedShape)>,
}

fn shape_of(part: &Convex) -> (Pose, SharedShape) {
    match part {
        Convex::Disc { center, radius } => {
            (Pose::translation(center[0], center[1]), SharedShape::ball(*radius))
        }
        Convex::Rect { center, half } => {
            (Pose::translation(center[0], center[1]), SharedShape::cuboid(half[0], half[1]))
        }
        Convex::Polygon { points } => {
            let pts = points.iter().map(|p| Vector::new(p[0], p[1])).collect();
            let shape = SharedShape::convex_polyline(pts)
                .expect("scene polygons are convex and counter-clockwise: this is a bug in video");
            (Pose::identity(), shape)
        }
    }
}

impl World {
    /// A world with the objects of a scene at rest and the pusher (lifted, so not colliding)
    /// at `pusher`, with physics steps of `dt` seconds.
    pub fn new(objects: &[ObjectSpec], pusher: [f32; 2], dt: f32) -> Self {
        let mut world = PhysicsWorld { gravity: Vector::ZERO, ..PhysicsWorld::default() };
        world.integration_parameters.dt = dt;
        // Objects are ~10 cm: the solver's tolerances (allowed overlap, prediction distance)
        // scale with the length unit, and so does the largest velocity at which it corrects an
        // overlap, which must stay well above the pusher's speed (up to 0.45 m/s).
        let ip = &mut world.integration_parameters;
        ip.length_unit = 0.1;
        ip.normalized_max_corrective_velocity = 30.0;
        // Contacts are predicted 1 cm ahead: more than the pusher moves in one physics step.
        ip.normalized_prediction_distance = 0.1;
        // Stiffer contacts than rapier's default (30 Hz): a pushed object keeps up with the
        // kinematic pusher instead of sinking into it.
        ip.contact_softness.natural_frequency = 120.0;
        let mut bodies = Vec::with_capacity(objects.len());
        for o in objects {
            let parts: Vec<(Pose, SharedShape)> = o.parts.iter().map(shape_of).collect();
            let rb = RigidBodyBuilder::dynamic()
                .translation(Vector::new(o.pose[0], o.pose[1]))
                .rotation(o.pose[2]);
            let shape = SharedShape::compound(parts.clone());
            let mp = shape.mass_properties(o.density);
            // The radius of gyration about the center of mass.
            let r_gyr2 = mp.principal_inertia() / mp.mass().max(1e-9);
            let collider = ColliderBuilder::new(shape)
                .density(o.density)
                .friction(o.friction)
                .restitution(0.0);
            let (handle, collider) = world.insert(rb, collider);
            // For a uniform pressure over a disc of the object's reach R, the friction torque
            // is μ·m·g·(2/3)R; the shapes are compact enough for that estimate.
            let r_eff = 2.0 / 3.0 * o.reach();
            let dv = o.table_friction * G * dt;
            let dw = dv * r_eff / r_gyr2.max(1e-9);
            bodies.push(Body { handle, collider, parts, dv, dw });
        }
        let rb = RigidBodyBuilder::kinematic_position_based()
            .translation(Vector::new(pusher[0], pusher[1]));
        let pusher_shape = SharedShape::ball(PUSHER_RADIUS);
        let (pusher, pusher_collider) =
            world.insert(rb, ColliderBuilder::new(pusher_shape.clone()).friction(0.5));
        world.colliders[pusher_collider].set_enabled(false);
        // Walls: 10 cm thick, just outside the table.
        let t = 0.05;
        let mut walls = Vec::new();
        for (x, y, hx, hy) in [
            (0.0, TABLE_HALF + t, TABLE_HALF + 2.0 * t, t),
            (0.0, -TABLE_HALF - t, TABLE_HALF + 2.0 * t, t),
            (TABLE_HALF + t, 0.0, t, TABLE_HALF + 2.0 * t),
            (-TABLE_HALF - t, 0.0, t, TABLE_HALF + 2.0 * t),
        ] {
            let shape = SharedShape::cuboid(hx, hy);
            let rb = RigidBodyBuilder::fixed().translation(Vector::new(x, y));
            world.insert(rb, ColliderBuilder::new(shape.clone()).friction(0.3));
            walls.push((Pose::translation(x, y), shape));
        }
        Self { world, bodies, pusher, pusher_collider, pusher_shape, walls }
    }

    /// Number of objects.
    pub fn len(&self) -> usize {
        self.bodies.len()
    }

    /// Whether the world has no objects.
    pub fn is_empty(&self) -> bool {
        self.bodies.is_empty()
    }

    /// The pose of object `i`.
    pub fn pose(&self, i: usize) -> Pose3 {
        let b = &self.world.bodies[self.bodies[i].handle];
        let p = b.translation();
        [p.x, p.y, b.rotation().angle()]
    }

    /// The linear and angular velocity of object `i`.
    pub fn velocity(&self, i: usize) -> [f32; 3] {
        let b = &self.world.bodies[self.bodies[i].handle];
        let v = b.linvel();
        [v.x, v.y, b.angvel()]
    }

    /// Whether the pusher collides (it does not while lifted).
    pub fn pusher_enabled(&self) -> bool {
        self.world.colliders[self.pusher_collider].is_enabled()
    }

    /// The pusher's position.
    pub fn pusher(&self) -> [f32; 2] {
        let p = self.world.bodies[self.pusher].translation();
        [p.x, p.y]
    }

    /// The world-frame parts of object `i`.
    fn world_parts(&self, i: usize) -> impl Iterator<Item = (Pose, &SharedShape)> + '_ {
        let pos = *self.world.bodies[self.bodies[i].handle].position();
        self.bodies[i].parts.iter().map(move |(local, shape)| (pos * *local, shape))
    }

    /// Whether a disc of `radius` at `at` overlaps (or comes within `margin` of) any object.
    pub fn disc_is_free(&self, at: [f32; 2], radius: f32, margin: f32) -> bool {
        let disc = parry::shape::Ball::new(radius + margin);
        let pos = Pose::translation(at[0], at[1]);
        (0..self.len()).filter(|&i| self.on_table(i)).all(|i| {
            self.world_parts(i).all(|(p, s)| {
                !parry::query::intersection_test(&pos, &disc, &p, s.as_ref())
                    .map(|r| r.intersecting)
                    .unwrap_or(true)
            })
        })
    }

    /// One physics step: the pusher moves (kinematically) to `to`, colliding if `down`; then
    /// table friction. The pusher is never switched on where it would overlap an object (the
    /// policy lowers it only onto free spots; this keeps a bug there from launching objects).
    pub fn step(&mut self, to: [f32; 2], down: bool) {
        let enable =
            down && (self.pusher_enabled() || self.disc_is_free(self.pusher(), PUSHER_RADIUS, 0.0));
        self.world.colliders[self.pusher_collider].set_enabled(enable);
        self.world.bodies[self.pusher].set_next_kinematic_translation(Vector::new(to[0], to[1]));
        self.world.step();
        for b in &self.bodies {
            let body = &mut self.world.bodies[b.handle];
            let v = body.linvel();
            let speed = v.length();
            let v = if speed <= b.dv { Vector::ZERO } else { v * ((speed - b.dv) / speed) };
            let w = body.angvel();
            let w = if w.abs() <= b.dw { 0.0 } else { w - b.dw * w.signum() };
            body.set_linvel(v, false);
            body.set_angvel(w, false);
        }
    }

    /// Which objects touch (come within `gap` of) the pusher, another object or a wall, each.
    pub fn touched(&self, gap: f32) -> Vec<bool> {
        let n = self.len();
        let mut touched = vec![false; n];
        let near =
            |p1: &Pose, s1: &dyn parry::shape::Shape, p2: &Pose, s2: &dyn parry::shape::Shape| {
                parry::query::distance(p1, s1, p2, s2).map(|d| d.distance <= gap).unwrap_or(true)
            };
        let pusher = Pose::translation(self.pusher()[0], self.pusher()[1]);
        for i in (0..n).filter(|&i| self.on_table(i)) {
            for (p, s) in self.world_parts(i) {
                let hit_pusher = self.pusher_enabled()
                    && near(&p, s.as_ref(), &pusher, self.pusher_shape.as_ref());
                let hit_wall =
                    self.walls.iter().any(|(wp, ws)| near(&p, s.as_ref(), wp, ws.as_ref()));
                if hit_pusher || hit_wall {
                    touched[i] = true;
                }
                for j in (i + 1..n).filter(|&j| self.on_table(j)) {
                    if self.world_parts(j).any(|(q, t)| near(&p, s.as_ref(), &q, t.as_ref())) {
                        touched[i] = true;
                        touched[j] = true;
                    }
                }
            }
        }
        touched
    }

    /// The deepest interpenetration (m) between any two objects, an object and the pusher (when
    /// it collides) or an object and a wall; 0 when nothing overlaps.
    pub fn max_penetration(&self) -> f32 {
        self.penetrations().into_iter().fold(0.0, f32::max)
    }

    /// The deepest interpenetration (m) of an object with the pusher, with a wall and with
    /// another object.
    pub fn penetrations(&self) -> [f32; 3] {
        let depth =
            |p1: &Pose, s1: &dyn parry::shape::Shape, p2: &Pose, s2: &dyn parry::shape::Shape| {
                match parry::query::contact(p1, s1, p2, s2, 0.0) {
                    Ok(Some(c)) => (-c.dist).max(0.0),
                    _ => 0.0,
                }
            };
        let pusher = Pose::translation(self.pusher()[0], self.pusher()[1]);
        let mut worst = [0.0f32; 3];
        for i in (0..self.len()).filter(|&i| self.on_table(i)) {
            for (p, s) in self.world_parts(i) {
                if self.pusher_enabled() {
                    let d = depth(&p, s.as_ref(), &pusher, self.pusher_shape.as_ref());
                    worst[0] = worst[0].max(d);
                }
                for (wp, ws) in &self.walls {
                    worst[1] = worst[1].max(depth(&p, s.as_ref(), wp, ws.as_ref()));
                }
                for j in (i + 1..self.len()).filter(|&j| self.on_table(j)) {
                    for (q, t) in self.world_parts(j) {
                        worst[2] = worst[2].max(depth(&p, s.as_ref(), &q, t.as_ref()));
                    }
                }
            }
        }
        worst
    }

    /// Whether object `i` lies on the table (it collides); objects are on the table unless
    /// [`World::lift`] took them off (pick_sim's gripper).
    pub fn on_table(&self, i: usize) -> bool {
        self.world.colliders[self.bodies[i].collider].is_enabled()
    }

    /// Takes object `i` off the table: it stops colliding and stays where [`World::carry`]
    /// puts it (the gripper of pick_sim holds it).
    pub fn lift(&mut self, i: usize) {
        let b = &self.bodies[i];
        self.world.colliders[b.collider].set_enabled(false);
        let body = &mut self.world.bodies[b.handle];
        body.set_linvel(Vector::ZERO, false);
        body.set_angvel(0.0, false);
    }

    /// Moves a lifted object to `pose` (it does not collide on the way).
    pub fn carry(&mut self, i: usize, [x, y, a]: Pose3) {
        let body = &mut self.world.bodies[self.bodies[i].handle];
        body.set_position(Pose::new(Vector::new(x, y), a), false);
        body.set_linvel(Vector::ZERO, false);
        body.set_angvel(0.0, false);
    }

    /// Puts a lifted object back on the table where it is, moving with `velocity` (linear
    /// m/s and angular rad/s), from where table friction stops it.
    pub fn place(&mut self, i: usize, velocity: [f32; 3]) {
        let b = &self.bodies[i];
        self.world.colliders[b.collider].set_enabled(true);
        let body = &mut self.world.bodies[b.handle];
        body.set_linvel(Vector::new(velocity[0], velocity[1]), true);
        body.set_angvel(velocity[2], true);
    }

    /// Whether object `i` at `pose` would stay `margin` clear of every other object on the
    /// table and of the walls.
    pub fn fits(&self, i: usize, [x, y, a]: Pose3, margin: f32) -> bool {
        let pos = Pose::new(Vector::new(x, y), a);
        let apart =
            |p1: &Pose, s1: &dyn parry::shape::Shape, p2: &Pose, s2: &dyn parry::shape::Shape| {
                parry::query::distance(p1, s1, p2, s2).map(|d| d.distance > margin).unwrap_or(false)
            };
        self.bodies[i].parts.iter().all(|(local, s)| {
            let p = pos * *local;
            let clear_walls =
                self.walls.iter().all(|(wp, ws)| apart(&p, s.as_ref(), wp, ws.as_ref()));
            clear_walls
                && (0..self.len()).filter(|&j| j != i && self.on_table(j)).all(|j| {
                    self.world_parts(j).all(|(q, t)| apart(&p, s.as_ref(), &q, t.as_ref()))
                })
        })
    }
}
