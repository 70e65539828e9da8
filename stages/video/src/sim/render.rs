//! The camera: the table seen from straight above, drawn at `supersample` times the output
//! resolution by scanline filling of convex shapes, area-downsampled (box filter) to the output
//! resolution as the original data was area-resized, plus mild per-pixel sensor noise.
//!
//! Pixel convention: row 0 is the table's far edge (y = +0.5 m), column 0 its left edge
//! (x = −0.5 m); output pixel (r, c) covers x ∈ [−0.5 + c/n, −0.5 + (c+1)/n] and
//! y ∈ [0.5 − (r+1)/n, 0.5 − r/n] for an n×n image, RGB, 8 bits, row-major HWC.

use super::arm::inverse_kinematics;
use super::scene::{Convex, ObjectSpec, Rgb, TableSpec, Texture};
use super::world::Pose3;
use super::{ARM_BASE, PUSHER_RADIUS, TABLE_HALF, Z_DOWN};
use rand::RngCore;
use rand_chacha::ChaCha8Rng;

/// Table base color (light wood).
const TABLE: [f32; 3] = [196.0, 166.0, 122.0];
/// Arm colors: base, upper arm, forearm, joints, the pusher.
const ARM_BASE_COLOR: Rgb = [60, 60, 66];
const UPPER_ARM: Rgb = [88, 90, 98];
const FOREARM: Rgb = [125, 128, 138];
const JOINT: Rgb = [45, 45, 50];
const PUSHER: Rgb = [30, 30, 34];
/// Widths (m) of the upper arm and the forearm, and the radius of the joints.
const UPPER_WIDTH: f32 = 0.075;
const FOREARM_WIDTH: f32 = 0.055;
const JOINT_RADIUS: f32 = 0.045;

/// How a shape is painted.
#[derive(Clone, Copy, Debug)]
pub enum Paint {
    Solid(Rgb),
    /// Darkens what is already there to this fraction of its brightness (a shadow).
    Darken(f32),
    /// Stripes of `a` and `b`: stripe index `⌊(p − origin)·dir⌋` (pixel units; `dir` already
    /// divided by the stripe width), even → `a`.
    Stripes {
        a: Rgb,
        b: Rgb,
        origin: [f32; 2],
        dir: [f32; 2],
    },
}

impl Paint {
    #[inline(always)]
    fn at(&self, u: f32, v: f32) -> Rgb {
        match *self {
            Paint::Solid(c) => c,
            Paint::Darken(_) => {
                unreachable!("a shadow has no color of its own: this is a bug in video")
            }
            Paint::Stripes { a, b, origin, dir } => {
                let s = (u - origin[0]) * dir[0] + (v - origin[1]) * dir[1];
                if (s.floor() as i64) & 1 == 0 {
                    a
                } else {
                    b
                }
            }
        }
    }
}

/// A hi-res RGB canvas with the table frame mapped onto pixel coordinates.
pub struct Canvas {
    /// Side in pixels.
    n: usize,
    /// Pixels per metre.
    scale: f32,
    pub rgb: Vec<u8>,
}

impl Canvas {
    fn new(n: usize) -> Self {
        Self { n, scale: n as f32 / (2.0 * TABLE_HALF), rgb: vec![0; n * n * 3] }
    }

    /// Pixels per metre.
    pub fn scale(&self) -> f32 {
        self.scale
    }

    /// Pixel coordinates (column, row; pixel centers at integers) of a table point.
    #[inline]
    pub fn px(&self, p: [f32; 2]) -> [f32; 2] {
        [(p[0] + TABLE_HALF) * self.scale - 0.5, (TABLE_HALF - p[1]) * self.scale - 0.5]
    }

    #[inline(always)]
    fn span(&mut self, row: usize, u0: f32, u1: f32, paint: &Paint) {
        let lo = u0.ceil().max(0.0) as usize;
        let hi = (u1.floor() + 1.0).clamp(0.0, self.n as f32) as usize;
        if lo >= hi {
            return;
        }
        let line = &mut self.rgb[row * self.n * 3..(row + 1) * self.n * 3];
        match paint {
            Paint::Solid(c) => {
                for px in line[lo * 3..hi * 3].chunks_exact_mut(3) {
                    px.copy_from_slice(c);
                }
            }
            Paint::Darken(f) => {
                for px in line[lo * 3..hi * 3].iter_mut() {
                    *px = (*px as f32 * f).round() as u8;
                }
            }
            Paint::Stripes { .. } => {
                for (j, px) in (lo..hi).zip(line[lo * 3..hi * 3].chunks_exact_mut(3)) {
                    px.copy_from_slice(&paint.at(j as f32, row as f32));
                }
            }
        }
    }

    /// The rows whose centers lie in `[v0, v1]`.
    fn rows(&self, v0: f32, v1: f32) -> std::ops::Range<usize> {
        let lo = v0.ceil().max(0.0) as usize;
        let hi = (v1.floor() + 1.0).clamp(0.0, self.n as f32) as usize;
        lo..hi.max(lo)
    }

    /// Fills a disc (table frame).
    pub fn disc(&mut self, c: [f32; 2], r: f32, paint: &Paint) {
        let [cu, cv] = self.px(c);
        let r = r * self.scale;
        for row in self.rows(cv - r, cv + r) {
            let dv = row as f32 - cv;
            let h = (r * r - dv * dv).max(0.0).sqrt();
            self.span(row, cu - h, cu + h, paint);
        }
    }

    /// Fills a convex polygon (table frame, either orientation).
    pub fn polygon(&mut self, pts: &[[f32; 2]], paint: &Paint) {
        let mut q = [[0.0f32; 2]; 8];
        let k = pts.len().min(8);
        for (d, p) in q.iter_mut().zip(pts) {
            *d = self.px(*p);
        }
        let q = &q[..k];
        let (v0, v1) = q.iter().fold((f32::MAX, f32::MIN), |(a, b), p| (a.min(p[1]), b.max(p[1])));
        for row in self.rows(v0, v1) {
            let v = row as f32;
            let (mut u0, mut u1) = (f32::MAX, f32::MIN);
            for e in 0..k {
                let (a, b) = (q[e], q[(e + 1) % k]);
                let (lo, hi) = if a[1] <= b[1] { (a, b) } else { (b, a) };
                if v < lo[1] || v > hi[1] {
                    continue;
                }
                let u = if hi[1] - lo[1] > 1e-6 {
                    lo[0] + (v - lo[1]) / (hi[1] - lo[1]) * (hi[0] - lo[0])
                } else {
                    u0 = u0.min(lo[0].min(hi[0]));
                    u1 = u1.max(lo[0].max(hi[0]));
                    continue;
                };
                u0 = u0.min(u);
                u1 = u1.max(u);
            }
            if u0 <= u1 {
                self.span(row, u0, u1, paint);
            }
        }
    }

    /// Fills a capsule: the segment `a`–`b` thickened to `width`.
    pub fn capsule(&mut self, a: [f32; 2], b: [f32; 2], width: f32, paint: &Paint) {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = (dx * dx + dy * dy).sqrt().max(1e-6);
        let (nx, ny) = (-dy / len * width / 2.0, dx / len * width / 2.0);
        let quad = [
            [a[0] + nx, a[1] + ny],
            [b[0] + nx, b[1] + ny],
            [b[0] - nx, b[1] - ny],
            [a[0] - nx, a[1] - ny],
        ];
        self.polygon(&quad, paint);
        self.disc(a, width / 2.0, paint);
        self.disc(b, width / 2.0, paint);
    }
}

/// The renderer of one sequence: its table background, drawn once, and the output settings.
pub struct Renderer {
    canvas: Canvas,
    background: Vec<u8>,
    supersample: usize,
    resolution: usize,
    /// Standard deviation of the sensor noise in 8-bit levels.
    noise: f32,
}

/// A darker shade of a color (for stripes).
fn shade(c: Rgb, f: f32) -> Rgb {
    c.map(|v| (v as f32 * f).round() as u8)
}

impl Renderer {
    pub fn new(table: &TableSpec, resolution: usize, supersample: usize, noise: f32) -> Self {
        let n = resolution * supersample;
        let mut canvas = Canvas::new(n);
        // Wood grain: a profile along the grain direction, looked up from a table 8 samples a
        // pixel fine, and a brightness gradient toward the far edge.
        let (ca, sa) = (libm::cosf(table.angle), libm::sinf(table.angle));
        let fine = 8.0 * canvas.scale;
        let reach = 2.0 * TABLE_HALF * 1.5;
        let lut_len = (2.0 * reach * fine) as usize + 2;
        let two_pi = 2.0 * std::f32::consts::PI;
        let lut: Vec<f32> = (0..lut_len)
            .map(|k| {
                let u = k as f32 / fine - reach;
                let w = u / table.period + table.phase;
                1.0 + 0.045 * libm::sinf(two_pi * w) + 0.02 * libm::sinf(two_pi * (2.7 * w + 0.3))
            })
            .collect();
        for i in 0..n {
            let y = TABLE_HALF - (i as f32 + 0.5) / canvas.scale;
            let light = 1.0 + table.light * (y / (2.0 * TABLE_HALF));
            for j in 0..n {
                let x = (j as f32 + 0.5) / canvas.scale - TABLE_HALF;
                let u = x * ca + y * sa;
                let g = lut[((u + reach) * fine) as usize] * light;
                let px = &mut canvas.rgb[(i * n + j) * 3..(i * n + j) * 3 + 3];
                for (d, t) in px.iter_mut().zip(TABLE) {
                    *d = (t * g).round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        let background = canvas.rgb.clone();
        Self { canvas, background, supersample, resolution, noise }
    }

    /// Draws one frame: the objects at `poses`, then the arm over them with the pusher at
    /// `pusher` and height `z`; returns the downsampled, noisy image (`resolution²·3` bytes).
    pub fn frame(
        &mut self,
        objects: &[ObjectSpec],
        poses: &[Pose3],
        pusher: [f32; 2],
        z: f32,
        noise: &mut ChaCha8Rng,
    ) -> Vec<u8> {
        self.clear();
        for (o, pose) in objects.iter().zip(poses) {
            self.object(o, *pose);
        }
        self.arm(pusher, z);
        self.finish(noise)
    }

    /// Starts a frame drawn piece by piece (pick_sim's): the table alone.
    pub fn clear(&mut self) {
        self.canvas.rgb.copy_from_slice(&self.background);
    }

    /// The hi-res canvas of the frame being drawn.
    pub fn canvas(&mut self) -> &mut Canvas {
        &mut self.canvas
    }

    /// Ends a frame: the downsampled, noisy image (`resolution²·3` bytes).
    pub fn finish(&mut self, noise: &mut ChaCha8Rng) -> Vec<u8> {
        let mut image = self.downsample();
        add_noise(&mut image, self.noise, noise);
        image
    }

    /// Draws an object at `pose` as push_sim does (its parts in its color or stripes).
    pub fn object(&mut self, o: &ObjectSpec, [x, y, a]: Pose3) {
        let (c, s) = (libm::cosf(a), libm::sinf(a));
        let to_world = |p: [f32; 2]| [x + c * p[0] - s * p[1], y + s * p[0] + c * p[1]];
        let paint = match o.texture {
            Texture::Solid => Paint::Solid(o.color),
            Texture::Stripes { width, angle } => {
                // The stripe direction in pixel coordinates (v points down the table).
                let (cw, sw) = (libm::cosf(angle + a), libm::sinf(angle + a));
                let k = 1.0 / (width * self.canvas.scale);
                Paint::Stripes {
                    a: o.color,
                    b: shade(o.color, 0.55),
                    origin: self.canvas.px([x, y]),
                    dir: [cw * k, -sw * k],
                }
            }
        };
        for part in &o.parts {
            match part {
                Convex::Disc { center, radius } => {
                    self.canvas.disc(to_world(*center), *radius, &paint)
                }
                Convex::Rect { center: [cx, cy], half: [hx, hy] } => {
                    let quad = [
                        [cx - hx, cy - hy],
                        [cx + hx, cy - hy],
                        [cx + hx, cy + hy],
                        [cx - hx, cy + hy],
                    ];
                    self.canvas.polygon(&quad.map(to_world), &paint);
                }
                Convex::Polygon { points } => {
                    let pts: Vec<[f32; 2]> = points.iter().map(|p| to_world(*p)).collect();
                    self.canvas.polygon(&pts, &paint);
                }
            }
        }
    }

    fn arm(&mut self, ee: [f32; 2], z: f32) {
        let (elbow, _) = inverse_kinematics(ee);
        let c = &mut self.canvas;
        c.disc(ARM_BASE, 0.09, &Paint::Solid(ARM_BASE_COLOR));
        c.capsule(ARM_BASE, elbow, UPPER_WIDTH, &Paint::Solid(UPPER_ARM));
        c.disc(elbow, JOINT_RADIUS, &Paint::Solid(JOINT));
        c.capsule(elbow, ee, FOREARM_WIDTH, &Paint::Solid(FOREARM));
        // The pusher looks larger and lighter the higher it is (closer to the camera).
        let lift = ((z - Z_DOWN) / 0.1).clamp(0.0, 1.0);
        let r = PUSHER_RADIUS * (1.0 + 0.35 * lift);
        let col = PUSHER.map(|v| (v as f32 + 60.0 * lift) as u8);
        c.disc(ee, r, &Paint::Solid(col));
    }

    /// Box-filter downsampling by `supersample`, rounding to nearest.
    fn downsample(&self) -> Vec<u8> {
        let (n, ss, res) = (self.canvas.n, self.supersample, self.resolution);
        let mut out = vec![0u8; res * res * 3];
        let area = (ss * ss) as u32;
        let mut acc = vec![0u32; res * 3];
        for r in 0..res {
            acc.iter_mut().for_each(|a| *a = 0);
            for i in r * ss..(r + 1) * ss {
                let line = &self.canvas.rgb[i * n * 3..(i + 1) * n * 3];
                for (c, block) in line.chunks_exact(ss * 3).enumerate() {
                    let a = &mut acc[c * 3..c * 3 + 3];
                    for px in block.chunks_exact(3) {
                        a[0] += px[0] as u32;
                        a[1] += px[1] as u32;
                        a[2] += px[2] as u32;
                    }
                }
            }
            for (o, a) in out[r * res * 3..(r + 1) * res * 3].iter_mut().zip(&acc) {
                *o = ((a + area / 2) / area) as u8;
            }
        }
        out
    }
}

/// Adds sensor noise of standard deviation `sigma` (8-bit levels) to every byte, rounded and
/// clamped: approximately Gaussian (the centered sum of four uniform bytes, Irwin–Hall), one
/// 32-bit draw per byte from the sequence's noise stream.
fn add_noise(image: &mut [u8], sigma: f32, rng: &mut ChaCha8Rng) {
    if sigma <= 0.0 {
        return;
    }
    // Four uniform bytes sum to mean 510 and standard deviation sqrt(4·(256² − 1)/12).
    let k = sigma / (4.0 * (65535.0f32 / 12.0)).sqrt();
    let mut bytes = vec![0u8; image.len() * 4];
    rng.fill_bytes(&mut bytes);
    for (v, b) in image.iter_mut().zip(bytes.chunks_exact(4)) {
        let sum = b[0] as i32 + b[1] as i32 + b[2] as i32 + b[3] as i32 - 510;
        let d = (sum as f32 * k).round() as i32;
        *v = (*v as i32 + d).clamp(0, 255) as u8;
    }
}
