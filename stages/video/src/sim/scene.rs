//! What a sequence starts from: the objects (shape family, size, pose, mass, frictions, color
//! and texture) and the table's texture, drawn from the split's families and palettes.
//!
//! `train` and `test_seen` draw from the same families ([`Family::SEEN`]) and the seen palette;
//! `test_novel` from held-out families ([`Family::NOVEL`]), a disjoint palette and striped
//! textures, like the original data's push_testnovel with objects never seen in training.

use super::{Split, PUSHER_RANGE};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A shape family. Every shape is a union of convex parts ([`Convex`]) in the body frame, with
/// the body origin at the center of its bounding box.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Family {
    Disc,
    Box,
    LShape,
    TShape,
    Cross,
    UShape,
    Triangle,
}

impl Family {
    /// The families of `train` and `test_seen`.
    pub const SEEN: [Family; 4] = [Family::Disc, Family::Box, Family::LShape, Family::TShape];
    /// The held-out families of `test_novel`.
    pub const NOVEL: [Family; 3] = [Family::Cross, Family::UShape, Family::Triangle];

    pub fn name(self) -> &'static str {
        match self {
            Family::Disc => "disc",
            Family::Box => "box",
            Family::LShape => "l_shape",
            Family::TShape => "t_shape",
            Family::Cross => "cross",
            Family::UShape => "u_shape",
            Family::Triangle => "triangle",
        }
    }

    /// The convex parts of a shape of this family with half-extent `s` (the half-width of its
    /// bounding box along its long side) and `aspect` (0.5 to 1) for the proportions.
    pub fn parts(self, s: f32, aspect: f32) -> Vec<Convex> {
        // Bar thickness of the compound shapes.
        let t = s * (0.5 + 0.3 * aspect);
        let rect =
            |cx: f32, cy: f32, hx: f32, hy: f32| Convex::Rect { center: [cx, cy], half: [hx, hy] };
        match self {
            Family::Disc => vec![Convex::Disc { center: [0.0, 0.0], radius: s }],
            Family::Box => vec![rect(0.0, 0.0, s, s * aspect)],
            // A foot along the bottom and a bar up the left side.
            Family::LShape => vec![
                rect(0.0, -s + t / 2.0, s, t / 2.0),
                rect(-s + t / 2.0, t / 2.0, t / 2.0, s - t / 2.0),
            ],
            // A bar along the top and a stem down the middle.
            Family::TShape => {
                vec![rect(0.0, s - t / 2.0, s, t / 2.0), rect(0.0, -t / 2.0, t / 2.0, s - t / 2.0)]
            }
            Family::Cross => vec![rect(0.0, 0.0, s, t / 2.0), rect(0.0, 0.0, t / 2.0, s)],
            Family::UShape => vec![
                rect(0.0, -s + t / 2.0, s, t / 2.0),
                rect(-s + t / 2.0, t / 2.0, t / 2.0, s - t / 2.0),
                rect(s - t / 2.0, t / 2.0, t / 2.0, s - t / 2.0),
            ],
            // An isosceles triangle filling its bounding box.
            Family::Triangle => {
                let h = s * (0.8 + 0.2 * aspect);
                vec![Convex::Polygon { points: vec![[-s, -h], [s, -h], [0.0, h]] }]
            }
        }
    }
}

/// A convex part of a shape, in the body frame (metres).
#[derive(Clone, Debug, PartialEq)]
pub enum Convex {
    Disc {
        center: [f32; 2],
        radius: f32,
    },
    /// An axis-aligned rectangle (in the body frame) with its center and half sizes.
    Rect {
        center: [f32; 2],
        half: [f32; 2],
    },
    /// A convex polygon, counter-clockwise.
    Polygon {
        points: Vec<[f32; 2]>,
    },
}

impl Convex {
    /// The largest distance of a point of the part from the body origin.
    pub fn reach(&self) -> f32 {
        let norm = |p: [f32; 2]| (p[0] * p[0] + p[1] * p[1]).sqrt();
        match self {
            Convex::Disc { center, radius } => norm(*center) + radius,
            Convex::Rect { center: [cx, cy], half: [hx, hy] } => {
                norm([cx.abs() + hx, cy.abs() + hy])
            }
            Convex::Polygon { points } => points.iter().map(|&p| norm(p)).fold(0.0, f32::max),
        }
    }
}

/// An RGB color.
pub type Rgb = [u8; 3];

/// A palette: base colors, each drawn with a jitter of at most [`COLOR_JITTER`] per channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Palette {
    pub name: &'static str,
    pub colors: &'static [Rgb],
}

/// Largest change of a channel from its palette color.
pub const COLOR_JITTER: u8 = 12;

/// The palette of `train` and `test_seen`: saturated primaries.
pub const SEEN_PALETTE: Palette = Palette {
    name: "seen",
    colors: &[
        [200, 40, 40],
        [40, 160, 60],
        [40, 70, 200],
        [230, 200, 40],
        [240, 130, 30],
        [130, 50, 170],
    ],
};

/// The palette of `test_novel`: colors none of the seen ones come near.
pub const NOVEL_PALETTE: Palette = Palette {
    name: "novel",
    colors: &[
        [245, 150, 200],
        [20, 150, 150],
        [170, 230, 60],
        [30, 30, 100],
        [235, 235, 235],
        [35, 35, 35],
    ],
};

/// How an object's surface is drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Texture {
    /// One color.
    Solid,
    /// Stripes of the color and a darker shade, `width` metres wide at angle `angle` (rad) in
    /// the body frame.
    Stripes { width: f32, angle: f32 },
}

/// One object of a scene.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectSpec {
    pub family: Family,
    pub parts: Vec<Convex>,
    /// Initial pose: position (m) and angle (rad) in the table frame.
    pub pose: [f32; 3],
    /// Mass per area (kg/m²).
    pub density: f32,
    /// Coulomb friction coefficient against the table.
    pub table_friction: f32,
    /// Friction coefficient against the pusher and other objects.
    pub friction: f32,
    pub color: Rgb,
    pub texture: Texture,
}

impl ObjectSpec {
    /// The radius of the disc about the body origin that holds the shape.
    pub fn reach(&self) -> f32 {
        self.parts.iter().map(Convex::reach).fold(0.0, f32::max)
    }
}

/// The table's wood texture: grain along `angle` with the given period (m) and phase.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TableSpec {
    pub angle: f32,
    pub period: f32,
    pub phase: f32,
    /// Brightness gradient across the table (fraction, lighter toward the far edge).
    pub light: f32,
}

/// A sequence's starting scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub objects: Vec<ObjectSpec>,
    pub table: TableSpec,
}

impl Split {
    /// The shape families this split draws from.
    pub fn families(self) -> &'static [Family] {
        match self {
            Split::Train | Split::TestSeen => &Family::SEEN,
            Split::TestNovel => &Family::NOVEL,
        }
    }

    /// The palette this split draws from.
    pub fn palette(self) -> Palette {
        match self {
            Split::Train | Split::TestSeen => SEEN_PALETTE,
            Split::TestNovel => NOVEL_PALETTE,
        }
    }
}

/// Half-extents of objects (m): 8 to 14 cm across.
const SIZE: [f32; 2] = [0.04, 0.07];

/// Draws a scene of `count[0]..=count[1]` objects that do not overlap (a gap of at least 1 cm
/// between their enclosing discs), inside the pusher's range.
pub fn draw_scene(split: Split, count: [u32; 2], rng: &mut ChaCha8Rng) -> Scene {
    let n = rng.random_range(count[0]..=count[1]) as usize;
    let families = split.families();
    let palette = split.palette();
    let mut objects: Vec<ObjectSpec> = Vec::with_capacity(n);
    for _ in 0..n {
        let family = families[rng.random_range(0..families.len())];
        let s = rng.random_range(SIZE[0]..SIZE[1]);
        let aspect = rng.random_range(0.5f32..1.0);
        let parts = family.parts(s, aspect);
        let reach = parts.iter().map(Convex::reach).fold(0.0, f32::max);
        let base = palette.colors[rng.random_range(0..palette.colors.len())];
        let j = COLOR_JITTER as i16;
        let color = base.map(|c| (c as i16 + rng.random_range(-j..=j)).clamp(0, 255) as u8);
        let texture = match split {
            Split::TestNovel => Texture::Stripes {
                width: rng.random_range(0.012f32..0.02),
                angle: rng.random_range(0.0..std::f32::consts::PI),
            },
            _ => Texture::Solid,
        };
        let density = rng.random_range(0.5f32..2.0);
        let table_friction = rng.random_range(0.3f32..0.7);
        let friction = rng.random_range(0.2f32..0.6);
        // Rejection sampling of the position; an object that finds no room after 200 tries is
        // left out (deterministically: the same draws give the same outcome).
        let mut placed = None;
        for _ in 0..200 {
            let lim = PUSHER_RANGE - 0.02;
            let x = rng.random_range(-lim..lim);
            let y = rng.random_range(-lim..lim);
            let free = objects.iter().all(|o| {
                let (dx, dy) = (o.pose[0] - x, o.pose[1] - y);
                (dx * dx + dy * dy).sqrt() > o.reach() + reach + 0.01
            });
            if free {
                placed = Some([x, y]);
                break;
            }
        }
        let angle = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
        if let Some([x, y]) = placed {
            objects.push(ObjectSpec {
                family,
                parts,
                pose: [x, y, angle],
                density,
                table_friction,
                friction,
                color,
                texture,
            });
        }
    }
    let table = TableSpec {
        angle: rng.random_range(-0.3f32..0.3),
        period: rng.random_range(0.03f32..0.06),
        phase: rng.random_range(0.0f32..1.0),
        light: rng.random_range(0.0f32..0.08),
    };
    Scene { objects, table }
}
