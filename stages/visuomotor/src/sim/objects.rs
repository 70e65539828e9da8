//! The objects of the seed's table (bowl, towel, ball, plate, dumbbell, box) as 2-D shapes of
//! push_sim's convex parts, and their five colors (red, white, blue, yellow, black).
//!
//! Every shape has a narrow axis, the body's y axis, across which the gripper closes: the
//! discs are round, the towel, the box and the dumbbell are not (a dumbbell does not fit the
//! open gripper along its bar, a towel barely along its length).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use video::sim::scene::{Convex, Family, ObjectSpec, Rgb, Texture};

/// What an object is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ObjectKind {
    Bowl,
    Towel,
    Ball,
    Plate,
    Dumbbell,
    Box,
}

impl ObjectKind {
    pub const ALL: [ObjectKind; 6] = [
        ObjectKind::Bowl,
        ObjectKind::Towel,
        ObjectKind::Ball,
        ObjectKind::Plate,
        ObjectKind::Dumbbell,
        ObjectKind::Box,
    ];

    /// The word in commands and tables.
    pub fn name(self) -> &'static str {
        match self {
            ObjectKind::Bowl => "bowl",
            ObjectKind::Towel => "towel",
            ObjectKind::Ball => "ball",
            ObjectKind::Plate => "plate",
            ObjectKind::Dumbbell => "dumbbell",
            ObjectKind::Box => "box",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The convex parts of one instance, its size drawn within a few millimetres.
    pub fn parts(self, rng: &mut ChaCha8Rng) -> Vec<Convex> {
        let disc = |r: f32| vec![Convex::Disc { center: [0.0, 0.0], radius: r }];
        let rect = |hx: f32, hy: f32| Convex::Rect { center: [0.0, 0.0], half: [hx, hy] };
        match self {
            ObjectKind::Ball => disc(rng.random_range(0.026..0.032)),
            ObjectKind::Bowl => disc(rng.random_range(0.042..0.047)),
            ObjectKind::Plate => disc(rng.random_range(0.052..0.057)),
            ObjectKind::Towel => {
                vec![rect(rng.random_range(0.062..0.068), rng.random_range(0.034..0.04))]
            }
            ObjectKind::Box => {
                let h = rng.random_range(0.04..0.045);
                vec![rect(h, h * rng.random_range(0.85..1.0))]
            }
            ObjectKind::Dumbbell => {
                let r = rng.random_range(0.023..0.027);
                let d = 0.045;
                vec![
                    Convex::Disc { center: [-d, 0.0], radius: r },
                    Convex::Rect { center: [0.0, 0.0], half: [d, 0.009] },
                    Convex::Disc { center: [d, 0.0], radius: r },
                ]
            }
        }
    }

    /// The push_sim family nearest in shape (the physics does not use it).
    fn family(self) -> Family {
        match self {
            ObjectKind::Bowl | ObjectKind::Ball | ObjectKind::Plate => Family::Disc,
            ObjectKind::Towel | ObjectKind::Box | ObjectKind::Dumbbell => Family::Box,
        }
    }

    /// Whether the shape is round (any gripper angle grasps it).
    pub fn is_round(self) -> bool {
        matches!(self, ObjectKind::Bowl | ObjectKind::Ball | ObjectKind::Plate)
    }
}

/// An object's color (the spec's `colour`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Color {
    Red,
    White,
    Blue,
    Yellow,
    Black,
}

impl Color {
    pub const ALL: [Color; 5] =
        [Color::Red, Color::White, Color::Blue, Color::Yellow, Color::Black];

    /// The word in commands and tables.
    pub fn name(self) -> &'static str {
        match self {
            Color::Red => "red",
            Color::White => "white",
            Color::Blue => "blue",
            Color::Yellow => "yellow",
            Color::Black => "black",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }

    /// The base RGB value (each instance is jittered by a few levels).
    pub fn rgb(self) -> Rgb {
        match self {
            Color::Red => [205, 38, 38],
            Color::White => [242, 242, 238],
            Color::Blue => [40, 72, 205],
            Color::Yellow => [238, 205, 35],
            Color::Black => [28, 28, 30],
        }
    }
}

/// One object on the table: what it is and its physics and look.
#[derive(Clone, Debug, PartialEq)]
pub struct Item {
    pub kind: ObjectKind,
    pub color: Color,
    /// Parts, initial pose, mass, frictions and drawn color, as push_sim's world takes them.
    pub spec: ObjectSpec,
}

impl Item {
    /// An instance of `kind` in `color` at `pose`, its size, mass and frictions drawn.
    pub fn draw(kind: ObjectKind, color: Color, pose: [f32; 3], rng: &mut ChaCha8Rng) -> Self {
        let parts = kind.parts(rng);
        let j = 8i16;
        let rgb = color.rgb().map(|c| (c as i16 + rng.random_range(-j..=j)).clamp(0, 255) as u8);
        let spec = ObjectSpec {
            family: kind.family(),
            parts,
            pose,
            density: rng.random_range(0.8f32..1.5),
            table_friction: rng.random_range(0.4f32..0.6),
            friction: rng.random_range(0.3f32..0.5),
            color: rgb,
            texture: Texture::Solid,
        };
        Self { kind, color, spec }
    }

    /// The radius of the disc about the body origin that holds the shape.
    pub fn reach(&self) -> f32 {
        self.spec.reach()
    }
}

/// The extent (m) of a shape along the unit direction `u` of its body frame.
pub fn extent(parts: &[Convex], u: [f32; 2]) -> f32 {
    let dot = |p: [f32; 2]| p[0] * u[0] + p[1] * u[1];
    let (mut lo, mut hi) = (f32::MAX, f32::MIN);
    for part in parts {
        match part {
            Convex::Disc { center, radius } => {
                lo = lo.min(dot(*center) - radius);
                hi = hi.max(dot(*center) + radius);
            }
            Convex::Rect { center: [cx, cy], half: [hx, hy] } => {
                for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                    let d = dot([cx + sx * hx, cy + sy * hy]);
                    lo = lo.min(d);
                    hi = hi.max(d);
                }
            }
            Convex::Polygon { points } => {
                for &p in points {
                    lo = lo.min(dot(p));
                    hi = hi.max(dot(p));
                }
            }
        }
    }
    (hi - lo).max(0.0)
}

/// Whether the body-frame point `p` lies inside the shape.
pub fn contains(parts: &[Convex], p: [f32; 2]) -> bool {
    parts.iter().any(|part| match part {
        Convex::Disc { center, radius } => {
            let (dx, dy) = (p[0] - center[0], p[1] - center[1]);
            dx * dx + dy * dy <= radius * radius
        }
        Convex::Rect { center, half } => {
            (p[0] - center[0]).abs() <= half[0] && (p[1] - center[1]).abs() <= half[1]
        }
        Convex::Polygon { points } => {
            let k = points.len();
            (0..k).all(|e| {
                let (a, b) = (points[e], points[(e + 1) % k]);
                (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= 0.0
            })
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn extents_and_containment_of_a_dumbbell() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let parts = ObjectKind::Dumbbell.parts(&mut rng);
        let along = extent(&parts, [1.0, 0.0]);
        let across = extent(&parts, [0.0, 1.0]);
        assert!(along > 0.13 && across < 0.06, "{along} {across}");
        assert!(contains(&parts, [0.045, 0.02]));
        assert!(contains(&parts, [0.0, 0.0]));
        assert!(!contains(&parts, [0.0, 0.015]));
        let tri = [Convex::Polygon { points: vec![[-1.0, -1.0], [1.0, -1.0], [0.0, 1.0]] }];
        assert!(contains(&tri, [0.0, 0.0]) && !contains(&tri, [0.9, 0.9]));
        assert!((extent(&tri, [0.0, 1.0]) - 2.0).abs() < 1e-6);
    }

    #[test]
    fn names_round_trip() {
        for k in ObjectKind::ALL {
            assert_eq!(ObjectKind::from_name(k.name()), Some(k));
        }
        for c in Color::ALL {
            assert_eq!(Color::from_name(c.name()), Some(c));
        }
        assert_eq!(ObjectKind::from_name("cup"), None);
    }
}
