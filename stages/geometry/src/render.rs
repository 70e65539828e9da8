//! A small software rasterizer for looking at meshes: flat-shaded, z-buffered, orthographic
//! thumbnails laid out in a grid, like the paper's figures 4 and 7. The result is an RGB
//! image; encoding (PNG) is left to the caller.
//!
//! Each mesh is framed on its own: centered on its bounding-box center and scaled so that its
//! bounding sphere fills the thumbnail. The camera looks from `azimuth` around +z and
//! `elevation` above the xy-plane; the light comes from over the viewer's left shoulder.
//! Faces are lit on both sides, so inconsistent winding still reads.

use rayon::prelude::*;

use crate::Mesh;

/// How thumbnails look and are laid out.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderConfig {
    /// Thumbnail side in pixels.
    pub size: usize,
    /// Thumbnails per row.
    pub columns: usize,
    /// Pixels between thumbnails and around the grid.
    pub gap: usize,
    /// Camera azimuth around +z, degrees.
    pub azimuth: f32,
    /// Camera elevation above the xy-plane, degrees.
    pub elevation: f32,
    /// Samples per pixel along each axis (antialiasing).
    pub supersample: usize,
    pub background: [u8; 3],
    /// The surface color under full light.
    pub color: [u8; 3],
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            size: 128,
            columns: 8,
            gap: 4,
            azimuth: 35.0,
            elevation: 25.0,
            supersample: 2,
            background: [255, 255, 255],
            color: [150, 175, 215],
        }
    }
}

/// An RGB image, rows top to bottom, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

impl Image {
    pub fn new(width: usize, height: usize, color: [u8; 3]) -> Self {
        Self {
            width,
            height,
            rgb: color.iter().copied().cycle().take(width * height * 3).collect(),
        }
    }

    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = 3 * (x + self.width * y);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }
}

/// The grid of thumbnails, `config.columns` per row (fewer when there are fewer meshes).
pub fn grid(meshes: &[&Mesh], config: &RenderConfig) -> Image {
    let columns = config.columns.max(1).min(meshes.len().max(1));
    let rows = meshes.len().div_ceil(columns).max(1);
    let (s, g) = (config.size, config.gap);
    let mut image = Image::new(g + columns * (s + g), g + rows * (s + g), config.background);
    let thumbs: Vec<Image> = meshes.par_iter().map(|m| thumbnail(m, config)).collect();
    for (k, thumb) in thumbs.iter().enumerate() {
        let (x0, y0) = (g + (k % columns) * (s + g), g + (k / columns) * (s + g));
        for y in 0..s {
            let src = &thumb.rgb[3 * s * y..3 * s * (y + 1)];
            let start = 3 * (x0 + image.width * (y0 + y));
            image.rgb[start..start + 3 * s].copy_from_slice(src);
        }
    }
    image
}

/// One `size × size` thumbnail of `mesh`.
pub fn thumbnail(mesh: &Mesh, config: &RenderConfig) -> Image {
    let ss = config.supersample.max(1);
    let big = config.size * ss;
    let (shade, coverage) = rasterize(mesh, big, config);
    let mut image = Image::new(config.size, config.size, config.background);
    let (bg, fg) = (config.background.map(|c| c as f32), config.color.map(|c| c as f32));
    for y in 0..config.size {
        for x in 0..config.size {
            let mut sum = [0.0f32; 3];
            for sy in 0..ss {
                for sx in 0..ss {
                    let i = (x * ss + sx) + big * (y * ss + sy);
                    let color = if coverage[i] { fg.map(|c| c * shade[i]) } else { bg };
                    for (s, c) in sum.iter_mut().zip(color) {
                        *s += c;
                    }
                }
            }
            let k = 3 * (x + config.size * y);
            for (out, s) in image.rgb[k..k + 3].iter_mut().zip(sum) {
                *out = (s / (ss * ss) as f32).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    image
}

/// Per-pixel light intensity and coverage at `side × side`.
fn rasterize(mesh: &Mesh, side: usize, config: &RenderConfig) -> (Vec<f32>, Vec<bool>) {
    let mut shade = vec![0.0f32; side * side];
    let mut depth = vec![f32::NEG_INFINITY; side * side];
    let mut coverage = vec![false; side * side];
    let finite: Vec<&[f32; 3]> =
        mesh.vertices.iter().filter(|v| v.iter().all(|c| c.is_finite())).collect();
    if finite.is_empty() || mesh.faces.is_empty() {
        return (shade, coverage);
    }
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for v in &finite {
        for i in 0..3 {
            lo[i] = lo[i].min(v[i]);
            hi[i] = hi[i].max(v[i]);
        }
    }
    let center: [f32; 3] = std::array::from_fn(|i| 0.5 * (lo[i] + hi[i]));
    let radius = finite
        .iter()
        .map(|v| (0..3).map(|i| (v[i] - center[i]).powi(2)).sum::<f32>().sqrt())
        .fold(0.0f32, f32::max)
        .max(f32::MIN_POSITIVE);
    let (az, el) = (config.azimuth.to_radians(), config.elevation.to_radians());
    let view = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
    let right = [-az.sin(), az.cos(), 0.0];
    let up = cross(view, right);
    let light = normalize(add(add(scale(view, 1.0), scale(up, 0.6)), scale(right, -0.5)));
    let half = side as f32 * 0.5;
    let zoom = half * 0.95 / radius;
    let project = |v: &[f32; 3]| {
        let p = [v[0] - center[0], v[1] - center[1], v[2] - center[2]];
        [half + dot(p, right) * zoom, half - dot(p, up) * zoom, dot(p, view)]
    };
    for f in &mesh.faces {
        let Some(corners) =
            f.iter().map(|&i| mesh.vertices.get(i as usize)).collect::<Option<Vec<_>>>()
        else {
            continue;
        };
        if corners.iter().any(|v| v.iter().any(|c| !c.is_finite())) {
            continue;
        }
        let normal = cross(sub(*corners[1], *corners[0]), sub(*corners[2], *corners[0]));
        let length = dot(normal, normal).sqrt();
        if length == 0.0 {
            continue;
        }
        let lit = 0.25 + 0.75 * (dot(normal, light) / length).abs();
        let p = [project(corners[0]), project(corners[1]), project(corners[2])];
        let area = edge(p[0], p[1], p[2]);
        if area.abs() < 1e-12 {
            continue;
        }
        let x0 = p.iter().map(|q| q[0]).fold(f32::INFINITY, f32::min).floor().max(0.0) as usize;
        let x1 = (p.iter().map(|q| q[0]).fold(f32::NEG_INFINITY, f32::max).ceil() as usize)
            .min(side - 1);
        let y0 = p.iter().map(|q| q[1]).fold(f32::INFINITY, f32::min).floor().max(0.0) as usize;
        let y1 = (p.iter().map(|q| q[1]).fold(f32::NEG_INFINITY, f32::max).ceil() as usize)
            .min(side - 1);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let s = [x as f32 + 0.5, y as f32 + 0.5, 0.0];
                let w = [
                    edge(p[1], p[2], s) / area,
                    edge(p[2], p[0], s) / area,
                    edge(p[0], p[1], s) / area,
                ];
                if w.iter().any(|&b| b < 0.0) {
                    continue;
                }
                let z = w[0] * p[0][2] + w[1] * p[1][2] + w[2] * p[2][2];
                let i = x + side * y;
                if z > depth[i] {
                    depth[i] = z;
                    shade[i] = lit;
                    coverage[i] = true;
                }
            }
        }
    }
    (shade, coverage)
}

fn edge(a: [f32; 3], b: [f32; 3], p: [f32; 3]) -> f32 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn add(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn scale(a: [f32; 3], s: f32) -> [f32; 3] {
    a.map(|c| c * s)
}

fn normalize(a: [f32; 3]) -> [f32; 3] {
    scale(a, 1.0 / dot(a, a).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Mesh {
        // A unit square in the xy-plane, seen from straight above.
        Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
            faces: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    fn top_view() -> RenderConfig {
        RenderConfig {
            size: 64,
            supersample: 1,
            azimuth: 0.0,
            elevation: 90.0,
            ..Default::default()
        }
    }

    #[test]
    fn a_square_from_above_covers_the_expected_area() {
        let config = top_view();
        let image = thumbnail(&square(), &config);
        let covered =
            (0..64 * 64).filter(|&i| image.pixel(i % 64, i / 64) != config.background).count();
        // The bounding sphere (radius √2/2) spans 0.95 of the side: the square's side is
        // 0.95·64/√2 ≈ 43 pixels, about 1824 pixels.
        let side = 0.95 * 64.0 / 2f64.sqrt();
        assert!((covered as f64 - side * side).abs() < 4.0 * side, "{covered}");
        assert_ne!(image.pixel(32, 32), config.background);
        assert_eq!(image.pixel(2, 2), config.background);
    }

    #[test]
    fn nearer_faces_hide_farther_ones() {
        // A flat square at height `flat` and a square tilted about the y axis through z = 0;
        // from above, the center pixel shows whichever is nearer, with its own flat shade.
        let scene = |flat: f32| {
            let mut mesh = square();
            mesh.vertices =
                vec![[0.0, 0.0, flat], [1.0, 0.0, flat], [1.0, 1.0, flat], [0.0, 1.0, flat]];
            mesh.vertices.extend([
                [0.0, 0.0, -0.5],
                [1.0, 0.0, 0.5],
                [1.0, 1.0, 0.5],
                [0.0, 1.0, -0.5],
            ]);
            mesh.faces.extend([[4, 5, 6], [4, 6, 7]]);
            mesh
        };
        let config = top_view();
        let center = 32 + 64 * 32;
        // The light is (view + 0.6·up − 0.5·right) normalized; from above, view = +z, so a flat
        // face gets 0.25 + 0.75 / √1.61.
        let flat_shade = 0.25 + 0.75 / 1.61f32.sqrt();
        let (shade, coverage) = rasterize(&scene(0.9), 64, &config);
        assert!(coverage[center]);
        assert!((shade[center] - flat_shade).abs() < 1e-3, "{}", shade[center]);
        let (shade, _) = rasterize(&scene(-0.9), 64, &config);
        assert!((shade[center] - flat_shade).abs() > 0.01, "the far flat square shows through");
    }

    #[test]
    fn grid_places_thumbnails_and_survives_empty_meshes() {
        let config = RenderConfig { size: 16, columns: 2, gap: 2, ..Default::default() };
        let empty = Mesh::default();
        let s = square();
        let image = grid(&[&s, &empty, &s], &config);
        assert_eq!((image.width, image.height), (2 + 2 * 18, 2 + 2 * 18));
        let blank =
            (0..16).all(|y| (0..16).all(|x| image.pixel(20 + x, 2 + y) == config.background));
        assert!(blank, "the empty mesh's cell is not blank");
        assert_eq!(image.rgb.len(), image.width * image.height * 3);
    }
}
