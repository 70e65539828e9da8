//! The world's invariants: a held object moves with the gripper, a released one falls back and
//! rests; nothing interpenetrates beyond a tolerance in the expert's episodes.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use video::sim::scene::TableSpec;
use visuomotor::sim::arm::{self, EePose, Joints, GRIP_OPEN};
use visuomotor::sim::expert::Expert;
use visuomotor::sim::objects::{Color, Item, ObjectKind};
use visuomotor::sim::rng::{EpisodeKey, Purpose};
use visuomotor::sim::runner::{run_episode, Condition, Observation, Policy, RunConfig};
use visuomotor::sim::task::{Scene, Task, TaskKind};
use visuomotor::sim::world::PickWorld;

use crate::expert::scene;

fn one_box() -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let item = Item::draw(ObjectKind::Box, Color::Red, [0.05, 0.1, 0.4], &mut rng);
    let start = arm::joints_for(EePose { x: 0.0, y: -0.3, yaw: 1.5 }, 0.1, GRIP_OPEN, &arm::rest());
    Scene {
        task: Task::Pick { object: ObjectKind::Box, color: Color::Red },
        items: vec![item],
        table: TableSpec { angle: 0.0, period: 0.04, phase: 0.0, light: 0.0 },
        start,
    }
}

/// Drives the world to an end-effector pose over `frames` frames.
fn go(world: &mut PickWorld, x: f32, y: f32, yaw: f32, z: f32, grip: f32, frames: usize) {
    for _ in 0..frames {
        let j: Joints = arm::joints_for(EePose { x, y, yaw }, z, grip, &world.joints());
        world.step(&j);
    }
}

#[test]
fn a_held_object_moves_with_the_gripper_and_a_released_one_falls_back_and_rests() {
    let scene = one_box();
    let mut world = PickWorld::new(&scene, 10);
    // The box lies at 0.4 rad: a gripper of that yaw closes across its narrow side.
    let yaw = 0.4;
    go(&mut world, 0.05, 0.1, yaw, 0.1, GRIP_OPEN, 12);
    go(&mut world, 0.05, 0.1, yaw, 0.03, GRIP_OPEN, 3);
    assert_eq!(world.held(), None, "an open gripper holds nothing");
    go(&mut world, 0.05, 0.1, yaw, 0.03, 0.0, 1);
    assert_eq!(world.held(), Some(0), "closed around the box");
    go(&mut world, 0.05, 0.1, yaw, 0.15, 0.0, 3);
    assert!(world.height(0) > 0.1, "lifted: {}", world.height(0));
    // Carried: the box keeps its place in the gripper's frame (it was grasped at its center).
    for (x, y, yaw2) in [(-0.1, 0.2, 0.9), (0.2, -0.1, 1.3), (0.0, 0.25, 0.4)] {
        go(&mut world, x, y, yaw2, 0.15, 0.0, 8);
        let ee = world.end_effector();
        let p = world.pose(0);
        assert!((p[0] - ee.x).hypot(p[1] - ee.y) < 1e-3, "{p:?} vs {ee:?}");
        assert!(!world.physics().on_table(0));
    }
    let rel0 = world.pose(0)[2] - world.end_effector().yaw;
    go(&mut world, 0.1, 0.2, 0.9, 0.15, 0.0, 6);
    let rel1 = world.pose(0)[2] - world.end_effector().yaw;
    assert!((rel0 - rel1).abs() < 1e-3, "turns with the gripper: {rel0} {rel1}");
    // Released: it falls back within a frame or two and lies still where it landed.
    go(&mut world, 0.1, 0.2, 0.9, 0.15, GRIP_OPEN, 1);
    assert_eq!(world.held(), None);
    go(&mut world, 0.1, 0.2, 0.9, 0.15, GRIP_OPEN, 2);
    assert_eq!(world.height(0), 0.0);
    assert!(world.physics().on_table(0) && !world.is_falling(0));
    let rest = world.pose(0);
    assert!((rest[0] - 0.1).hypot(rest[1] - 0.2) < 0.01, "{rest:?}");
    go(&mut world, -0.2, -0.1, 1.2, 0.15, GRIP_OPEN, 10);
    assert_eq!(world.pose(0), rest);
    assert_eq!(world.physics().velocity(0), [0.0; 3]);
}

#[test]
fn a_closed_gripper_away_from_the_center_catches_nothing() {
    let scene = one_box();
    let mut world = PickWorld::new(&scene, 10);
    go(&mut world, 0.05 + 0.035, 0.1, 0.4, 0.1, GRIP_OPEN, 12);
    go(&mut world, 0.05 + 0.035, 0.1, 0.4, 0.03, GRIP_OPEN, 3);
    go(&mut world, 0.05 + 0.035, 0.1, 0.4, 0.03, 0.0, 2);
    assert_eq!(world.held(), None);
    // Misaligned across a dumbbell's bar: it does not fit the open gripper.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut s = one_box();
    s.items = vec![Item::draw(ObjectKind::Dumbbell, Color::Blue, [0.0, 0.1, 0.0], &mut rng)];
    let mut world = PickWorld::new(&s, 10);
    let yaw = std::f32::consts::FRAC_PI_2; // fingers close along x, the bar's length
    go(&mut world, 0.0, 0.1, yaw, 0.1, GRIP_OPEN, 12);
    go(&mut world, 0.0, 0.1, yaw, 0.03, GRIP_OPEN, 3);
    go(&mut world, 0.0, 0.1, yaw, 0.03, 0.0, 2);
    assert_eq!(world.held(), None, "a dumbbell along the fingers does not fit");
    go(&mut world, 0.0, 0.1, yaw, 0.1, GRIP_OPEN, 2);
    go(&mut world, 0.0, 0.1, 0.0, 0.1, GRIP_OPEN, 6);
    go(&mut world, 0.0, 0.1, 0.0, 0.03, GRIP_OPEN, 3);
    go(&mut world, 0.0, 0.1, 0.0, 0.03, 0.0, 2);
    assert_eq!(world.held(), Some(0), "across the bar it does");
}

/// The expert in the loop, checking the world at every frame.
struct Checked {
    expert: Expert,
    worst: f32,
    frames: usize,
}

impl Policy for Checked {
    fn act(&mut self, obs: &Observation) -> Joints {
        self.worst = self.worst.max(obs.world.physics().max_penetration());
        self.frames += 1;
        self.expert.act(obs)
    }
}

#[test]
fn no_interpenetration_beyond_a_tolerance() {
    let mut worst = 0.0f32;
    let mut frames = 0;
    for kind in TaskKind::ALL {
        for condition in [Condition::Benign, Condition::Physical] {
            for id in 0..12 {
                let key = EpisodeKey { seed: 5, id, attempt: 0 };
                let s = scene(kind, &key);
                let expert = Expert::new(s.task, key.stream(Purpose::Expert));
                let mut p = Checked { expert, worst: 0.0, frames: 0 };
                let config = RunConfig { condition, ..RunConfig::default() };
                run_episode(&s, &key, &config, &mut p);
                worst = worst.max(p.worst);
                frames += p.frames;
            }
        }
    }
    assert_eq!(frames, 48 * 40);
    assert!(worst < 3e-3, "deepest overlap {worst} m");
}
