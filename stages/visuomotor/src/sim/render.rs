//! The camera of pick_sim: push_sim's renderer (the table drawn once, shapes filled at
//! `supersample` times the resolution, area-downsampled, sensor noise) with this world's
//! objects, the five-link arm and the gripper.
//!
//! Draw order: objects on the table (and a visual disturbance's moving distractor), the shadows
//! of lifted objects, the arm's links, lifted objects drawn larger the higher they are
//! ([`lift_scale`]), the gripper, and last a visual disturbance's occluder. A lifted object's
//! shadow is its footprint on the table, offset toward the lower right by half its height.

use rand_chacha::ChaCha8Rng;
use video::sim::render::{Canvas, Paint, Renderer};
use video::sim::scene::{Convex, Rgb};
use video::sim::world::Pose3;
use video::sim::ARM_BASE;

use super::arm;
use super::objects::{Item, ObjectKind};
use super::task::Scene;
use super::world::PickWorld;

/// How much larger a lifted object is drawn: 1 + 2.5·height (m).
pub fn lift_scale(height: f32) -> f32 {
    1.0 + 2.5 * height.max(0.0)
}

/// Offset (m) of a lifted object's shadow at `height`.
pub fn shadow_offset(height: f32) -> [f32; 2] {
    [0.5 * height, -0.5 * height]
}

const ARM_COLORS: [Rgb; 5] =
    [[84, 86, 94], [98, 100, 110], [112, 115, 125], [124, 127, 138], [136, 139, 150]];
const LINK_WIDTHS: [f32; 5] = [0.075, 0.062, 0.05, 0.04, 0.032];
const JOINT: Rgb = [45, 45, 50];
const BASE: Rgb = [60, 60, 66];
const FINGER: Rgb = [35, 35, 40];

/// What a visual disturbance adds to a frame.
#[derive(Clone, Debug, PartialEq)]
pub enum Overlay {
    /// An object drawn on the table at a pose (it has no physics).
    Object { item: Item, pose: Pose3 },
    /// A gray rectangle over everything (center, half sizes, angle).
    Occluder { center: [f32; 2], half: [f32; 2], angle: f32, color: Rgb },
}

/// The renderer of one episode.
pub struct PickRenderer {
    inner: Renderer,
}

fn shade(c: Rgb, f: f32) -> Rgb {
    c.map(|v| (v as f32 * f).round().clamp(0.0, 255.0) as u8)
}

fn lighten(c: Rgb, f: f32) -> Rgb {
    c.map(|v| (v as f32 + (255.0 - v as f32) * f).round() as u8)
}

/// Maps body-frame points of an object at `pose` drawn `scale` times larger to the table.
fn placer([x, y, a]: Pose3, scale: f32) -> impl Fn([f32; 2]) -> [f32; 2] {
    let (c, s) = (libm::cosf(a), libm::sinf(a));
    move |p| {
        let (u, v) = (p[0] * scale, p[1] * scale);
        [x + c * u - s * v, y + s * u + c * v]
    }
}

fn fill(canvas: &mut Canvas, parts: &[Convex], pose: Pose3, scale: f32, paint: &Paint) {
    let to = placer(pose, scale);
    for part in parts {
        match part {
            Convex::Disc { center, radius } => canvas.disc(to(*center), radius * scale, paint),
            Convex::Rect { center: [cx, cy], half: [hx, hy] } => {
                let quad = [
                    [cx - hx, cy - hy],
                    [cx + hx, cy - hy],
                    [cx + hx, cy + hy],
                    [cx - hx, cy + hy],
                ];
                canvas.polygon(&quad.map(&to), paint);
            }
            Convex::Polygon { points } => {
                let pts: Vec<[f32; 2]> = points.iter().map(|p| to(*p)).collect();
                canvas.polygon(&pts, paint);
            }
        }
    }
}

/// Draws an item at `pose`, `scale` times its size: its parts and the marks that tell the
/// objects apart (a bowl's dark hollow, a plate's flat center, a ball's highlight, a towel's
/// stripes, a box's lid, a dumbbell's darker bar).
pub fn draw_item(canvas: &mut Canvas, item: &Item, pose: Pose3, scale: f32) {
    let color = item.spec.color;
    let parts = &item.spec.parts;
    let paint = match item.kind {
        ObjectKind::Towel => {
            let k = 1.0 / (0.014 * scale * canvas.scale());
            let (c, s) = (libm::cosf(pose[2]), libm::sinf(pose[2]));
            Paint::Stripes {
                a: color,
                b: shade(color, 0.72),
                origin: canvas.px([pose[0], pose[1]]),
                dir: [c * k, -s * k],
            }
        }
        _ => Paint::Solid(color),
    };
    fill(canvas, parts, pose, scale, &paint);
    let r = parts.iter().map(Convex::reach).fold(0.0, f32::max);
    let at = placer(pose, scale);
    match item.kind {
        ObjectKind::Bowl => {
            canvas.disc(at([0.0, 0.0]), 0.68 * r * scale, &Paint::Solid(shade(color, 0.6)))
        }
        ObjectKind::Plate => {
            canvas.disc(at([0.0, 0.0]), 0.7 * r * scale, &Paint::Solid(shade(color, 0.88)))
        }
        ObjectKind::Ball => canvas.disc(
            at([-0.3 * r, 0.3 * r]),
            0.3 * r * scale,
            &Paint::Solid(lighten(color, 0.45)),
        ),
        ObjectKind::Box => {
            if let Some(Convex::Rect { half: [hx, hy], .. }) = parts.first() {
                let lid = [Convex::Rect { center: [0.0, 0.0], half: [hx * 0.7, hy * 0.7] }];
                fill(canvas, &lid, pose, scale, &Paint::Solid(shade(color, 0.82)));
            }
        }
        ObjectKind::Dumbbell => {
            if let Some(bar @ Convex::Rect { .. }) = parts.get(1) {
                fill(
                    canvas,
                    std::slice::from_ref(bar),
                    pose,
                    scale,
                    &Paint::Solid(shade(color, 0.7)),
                );
            }
        }
        ObjectKind::Towel => {}
    }
}

impl PickRenderer {
    pub fn new(scene: &Scene, resolution: usize, supersample: usize, noise: f32) -> Self {
        Self { inner: Renderer::new(&scene.table, resolution, supersample.max(1), noise) }
    }

    /// One frame of the world with a visual disturbance's `overlays`: `resolution²·3` bytes,
    /// push_sim's pixel convention.
    pub fn frame(
        &mut self,
        scene: &Scene,
        world: &PickWorld,
        overlays: &[Overlay],
        noise: &mut ChaCha8Rng,
    ) -> Vec<u8> {
        self.inner.clear();
        let c = self.inner.canvas();
        let mut lifted: Vec<usize> = Vec::new();
        for (i, item) in scene.items.iter().enumerate() {
            if world.height(i) > 0.0 || world.held() == Some(i) {
                lifted.push(i);
            } else {
                draw_item(c, item, world.pose(i), 1.0);
            }
        }
        for o in overlays {
            if let Overlay::Object { item, pose } = o {
                draw_item(c, item, *pose, 1.0);
            }
        }
        lifted.sort_by(|&a, &b| world.height(a).total_cmp(&world.height(b)));
        for &i in &lifted {
            let [x, y, a] = world.pose(i);
            let [dx, dy] = shadow_offset(world.height(i));
            fill(c, &scene.items[i].spec.parts, [x + dx, y + dy, a], 1.0, &Paint::Darken(0.62));
        }
        let joints = world.joints();
        draw_arm(c, &joints);
        for &i in &lifted {
            draw_item(c, &scene.items[i], world.pose(i), lift_scale(world.height(i)));
        }
        draw_gripper(c, &joints, world.finger_gap());
        for o in overlays {
            if let Overlay::Occluder { center, half, angle, color } = o {
                let r = [Convex::Rect { center: [0.0, 0.0], half: *half }];
                fill(c, &r, [center[0], center[1], *angle], 1.0, &Paint::Solid(*color));
            }
        }
        self.inner.finish(noise)
    }
}

fn draw_arm(c: &mut Canvas, joints: &arm::Joints) {
    let (pts, _) = arm::forward(joints);
    c.disc(ARM_BASE, 0.09, &Paint::Solid(BASE));
    for k in 0..5 {
        c.capsule(pts[k], pts[k + 1], LINK_WIDTHS[k], &Paint::Solid(ARM_COLORS[k]));
        if k > 0 {
            c.disc(pts[k], 0.55 * LINK_WIDTHS[k - 1], &Paint::Solid(JOINT));
        }
    }
}

/// The gripper: a palm across the last link's tip and two fingers at the gap, drawn larger and
/// lighter the higher it is (closer to the camera).
fn draw_gripper(c: &mut Canvas, joints: &arm::Joints, gap: f32) {
    let (pts, yaw) = arm::forward(joints);
    let ee = pts[5];
    let lift = ((joints[5] - arm::Z_MIN) / 0.1).clamp(0.0, 1.5);
    let k = 1.0 + 0.35 * lift;
    let col = FINGER.map(|v| (v as f32 + 50.0 * lift.min(1.0)) as u8);
    let d = [libm::cosf(yaw), libm::sinf(yaw)];
    let n = [-d[1], d[0]];
    let h = (gap / 2.0 + 0.006) * k;
    let at = |u: f32, v: f32| [ee[0] + d[0] * u + n[0] * v, ee[1] + d[1] * u + n[1] * v];
    let paint = Paint::Solid(col);
    c.capsule(at(-0.015 * k, -h), at(-0.015 * k, h), 0.012 * k, &paint);
    for side in [-1.0, 1.0] {
        c.capsule(at(-0.015 * k, side * h), at(0.02 * k, side * h), 0.011 * k, &paint);
    }
}
