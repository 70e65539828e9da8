//! Tasks and their text commands ("pick up red bowl", "push blue box to the left") and the
//! scene of an episode: the target, 1–3 distractors (never of the target's object and color,
//! so that the command names one object), the table and the arm's start.
//!
//! A push's lane (from behind the target to past its goal) is kept free of distractors, and the
//! target leaves room to be pushed before the wall: the scene admits the task.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use video::sim::scene::TableSpec;

use super::arm::{self, EePose, Joints};
use super::objects::{Color, Item, ObjectKind};
use super::PUSH_TRAVEL;

/// What to do with the target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TaskKind {
    Pick,
    Push,
}

impl TaskKind {
    pub const ALL: [TaskKind; 2] = [TaskKind::Pick, TaskKind::Push];

    pub fn name(self) -> &'static str {
        match self {
            TaskKind::Pick => "pick",
            TaskKind::Push => "push",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// Which way a push goes (left: −x).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Direction {
    Left,
    Right,
}

impl Direction {
    /// The sign of x along the push.
    pub fn sign(self) -> f32 {
        match self {
            Direction::Left => -1.0,
            Direction::Right => 1.0,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Direction::Left => "left",
            Direction::Right => "right",
        }
    }
}

/// A task as its command states it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Task {
    Pick { object: ObjectKind, color: Color },
    Push { object: ObjectKind, color: Color, direction: Direction },
}

impl Task {
    pub fn kind(&self) -> TaskKind {
        match self {
            Task::Pick { .. } => TaskKind::Pick,
            Task::Push { .. } => TaskKind::Push,
        }
    }

    pub fn object(&self) -> ObjectKind {
        match *self {
            Task::Pick { object, .. } | Task::Push { object, .. } => object,
        }
    }

    pub fn color(&self) -> Color {
        match *self {
            Task::Pick { color, .. } | Task::Push { color, .. } => color,
        }
    }

    /// The text command.
    pub fn command(&self) -> String {
        match self {
            Task::Pick { object, color } => format!("pick up {} {}", color.name(), object.name()),
            Task::Push { object, color, direction } => {
                format!("push {} {} to the {}", color.name(), object.name(), direction.name())
            }
        }
    }

    /// Reads a command written as [`Task::command`] writes it.
    pub fn parse(command: &str) -> Option<Task> {
        let words: Vec<&str> = command.split_whitespace().collect();
        match words.as_slice() {
            ["pick", "up", c, o] => {
                Some(Task::Pick { object: ObjectKind::from_name(o)?, color: Color::from_name(c)? })
            }
            ["push", c, o, "to", "the", d] => Some(Task::Push {
                object: ObjectKind::from_name(o)?,
                color: Color::from_name(c)?,
                direction: match *d {
                    "left" => Direction::Left,
                    "right" => Direction::Right,
                    _ => return None,
                },
            }),
            _ => None,
        }
    }
}

/// An episode's starting state.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub task: Task,
    /// The objects; the target is object 0.
    pub items: Vec<Item>,
    pub table: TableSpec,
    /// The arm's joints at frame 0.
    pub start: Joints,
}

/// Objects stay in this square (m) so that the arm reaches them with any gripper yaw.
pub const OBJECT_RANGE: f32 = 0.28;

/// Episode `id` of a cycle over every task, object and colour under `seed`, with 1–3
/// distractors: the scenes the examples and benchmarks run (task `id mod 2`, object
/// `⌊id / 2⌋ mod 6`, colour `id mod 5`), and the episode's key.
pub fn cycled_scene(seed: u64, id: u32) -> (Scene, super::rng::EpisodeKey) {
    let key = super::rng::EpisodeKey { seed, id, attempt: 0 };
    let kind = TaskKind::ALL[id as usize % TaskKind::ALL.len()];
    let object = ObjectKind::ALL[(id as usize / 2) % ObjectKind::ALL.len()];
    let color = Color::ALL[id as usize % Color::ALL.len()];
    let scene =
        draw_scene(kind, object, color, [1, 3], &mut key.stream(super::rng::Purpose::Scene));
    (scene, key)
}

/// Draws the scene of a task of `kind` on `object` in `color` with `distractors[0]..=[1]`
/// distractors.
pub fn draw_scene(
    kind: TaskKind,
    object: ObjectKind,
    color: Color,
    distractors: [u32; 2],
    rng: &mut ChaCha8Rng,
) -> Scene {
    let task = match kind {
        TaskKind::Pick => Task::Pick { object, color },
        TaskKind::Push => {
            let direction = if rng.random_bool(0.5) { Direction::Left } else { Direction::Right };
            Task::Push { object, color, direction }
        }
    };
    let r = OBJECT_RANGE;
    let angle =
        |rng: &mut ChaCha8Rng| rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
    let mut target = Item::draw(object, color, [0.0, 0.0, 0.0], rng);
    let (x, y) = match task {
        Task::Push { direction, .. } => {
            // Room for the push before the right or left end of the range.
            let room = PUSH_TRAVEL + 0.04;
            let x = rng.random_range(-r..r - room) * direction.sign();
            (x, rng.random_range(-0.25..0.25))
        }
        Task::Pick { .. } => (rng.random_range(-r..r), rng.random_range(-r..r)),
    };
    target.spec.pose = [x, y, angle(rng)];
    let mut items = vec![target];
    let n = rng.random_range(distractors[0]..=distractors[1]);
    for _ in 0..n {
        let (o, c) = loop {
            let o = ObjectKind::ALL[rng.random_range(0..ObjectKind::ALL.len())];
            let c = Color::ALL[rng.random_range(0..Color::ALL.len())];
            if (o, c) != (object, color) {
                break (o, c);
            }
        };
        let mut item = Item::draw(o, c, [0.0; 3], rng);
        // Rejection sampling; a distractor that finds no room in 200 tries is left out
        // (deterministically: the same draws give the same outcome).
        for _ in 0..200 {
            let (px, py) = (rng.random_range(-r..r), rng.random_range(-r..r));
            let clear = items.iter().all(|o| {
                let d = (o.spec.pose[0] - px).hypot(o.spec.pose[1] - py);
                d > o.reach() + item.reach() + 0.04
            });
            if clear && !in_lane(&task, &items[0], [px, py], item.reach()) {
                item.spec.pose = [px, py, angle(rng)];
                items.push(item);
                break;
            }
        }
    }
    let table = TableSpec {
        angle: rng.random_range(-0.3f32..0.3),
        period: rng.random_range(0.03f32..0.06),
        phase: rng.random_range(0.0f32..1.0),
        light: rng.random_range(0.0f32..0.08),
    };
    let ee = EePose {
        x: rng.random_range(-0.2..0.2),
        y: rng.random_range(-0.42..-0.32),
        yaw: rng.random_range(1.2..1.9),
    };
    let start = arm::joints_for(ee, super::Z_TRAVEL, arm::GRIP_OPEN, &arm::rest());
    Scene { task, items, table, start }
}

/// Whether a disc of `reach` at `p` enters the lane a push of `target` sweeps.
fn in_lane(task: &Task, target: &Item, p: [f32; 2], reach: f32) -> bool {
    let Task::Push { direction, .. } = task else {
        return false;
    };
    let [tx, ty, _] = target.spec.pose;
    let s = direction.sign();
    let (a, b) = (tx - s * (target.reach() + 0.09), tx + s * (PUSH_TRAVEL + target.reach() + 0.03));
    let (lo, hi) = (a.min(b) - reach, a.max(b) + reach);
    (lo..=hi).contains(&p[0]) && (p[1] - ty).abs() < target.reach() + reach + 0.04
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_round_trip() {
        for task in [
            Task::Pick { object: ObjectKind::Bowl, color: Color::Red },
            Task::Push { object: ObjectKind::Box, color: Color::Blue, direction: Direction::Left },
        ] {
            assert_eq!(Task::parse(&task.command()), Some(task));
        }
        assert_eq!(
            Task::Pick { object: ObjectKind::Bowl, color: Color::Red }.command(),
            "pick up red bowl"
        );
        assert_eq!(Task::parse("pick up green bowl"), None);
        assert_eq!(Task::parse("push red ball to the top"), None);
    }
}
