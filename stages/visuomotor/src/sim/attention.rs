//! Teacher attention (`specs/visuomotor.md`): the target's segmentation at 28×28 per frame,
//! and the loader's task-focused masked frame made from it.
//!
//! A cell holds the fraction of its area the target covers as drawn (lifted objects larger),
//! ignoring what occludes it, as 0–255 (8×8 samples a cell, rounded): one byte a cell, row 0
//! the table's far edge, as the image's pixels.

use video::sim::TABLE_HALF;

use super::objects::contains;
use super::render::lift_scale;
use super::task::Scene;
use super::world::PickWorld;

/// The segmentation's side.
pub const SIDE: usize = 28;
/// Its size in bytes (`attention` is `fixed_size_binary[784]`).
pub const CELLS: usize = SIDE * SIDE;
/// The pooled grid's side (28 / 7).
pub const POOLED: usize = 4;
/// Pooling window.
pub const POOL: usize = SIDE / POOLED;
/// Samples per cell side.
const SAMPLES: usize = 8;

/// The segmentation of object `target` (index into the scene) in the world as it is.
pub fn segmentation(scene: &Scene, world: &PickWorld, target: usize) -> [u8; CELLS] {
    let parts = &scene.items[target].spec.parts;
    let [x, y, a] = world.pose(target);
    let scale = if world.height(target) > 0.0 || world.held() == Some(target) {
        lift_scale(world.height(target))
    } else {
        1.0
    };
    let reach = scene.items[target].reach() * scale;
    let (c, s) = (libm::cosf(a), libm::sinf(a));
    let cell = 2.0 * TABLE_HALF / SIDE as f32;
    let mut out = [0u8; CELLS];
    for r in 0..SIDE {
        let y1 = TABLE_HALF - r as f32 * cell;
        if y1 - cell > y + reach || y1 < y - reach {
            continue;
        }
        for col in 0..SIDE {
            let x0 = -TABLE_HALF + col as f32 * cell;
            if x0 > x + reach || x0 + cell < x - reach {
                continue;
            }
            let mut hits = 0u32;
            for i in 0..SAMPLES {
                let py = y1 - (i as f32 + 0.5) * cell / SAMPLES as f32;
                for j in 0..SAMPLES {
                    let px = x0 + (j as f32 + 0.5) * cell / SAMPLES as f32;
                    let (dx, dy) = (px - x, py - y);
                    let local = [(c * dx + s * dy) / scale, (-s * dx + c * dy) / scale];
                    hits += contains(parts, local) as u32;
                }
            }
            let n = (SAMPLES * SAMPLES) as u32;
            out[r * SIDE + col] = ((hits * 255 + n / 2) / n) as u8;
        }
    }
    out
}

/// The 4×4 mask of a segmentation: max-pooled over 7×7 windows, then `pooled ≥ threshold`.
pub fn pooled_mask(attention: &[u8], threshold: u8) -> [bool; POOLED * POOLED] {
    assert_eq!(attention.len(), CELLS, "attention holds 28×28 bytes");
    let mut pooled = [0u8; POOLED * POOLED];
    for (r, row) in attention.chunks_exact(SIDE).enumerate() {
        for (c, &v) in row.iter().enumerate() {
            let k = (r / POOL) * POOLED + c / POOL;
            pooled[k] = pooled[k].max(v);
        }
    }
    pooled.map(|v| v >= threshold)
}

/// The task-focused frame: the 4×4 mask upsampled (nearest: pixel (r, c) of an n×n frame
/// takes cell (⌊4r/n⌋, ⌊4c/n⌋)) and multiplied into the RGB frame (masked pixels black).
pub fn task_focused(image: &[u8], n: usize, attention: &[u8], threshold: u8) -> Vec<u8> {
    assert_eq!(image.len(), n * n * 3, "an n×n RGB frame");
    let mask = pooled_mask(attention, threshold);
    let mut out = image.to_vec();
    for (r, row) in out.chunks_exact_mut(n * 3).enumerate() {
        let mr = r * POOLED / n;
        for (c, px) in row.chunks_exact_mut(3).enumerate() {
            if !mask[mr * POOLED + c * POOLED / n] {
                px.fill(0);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The definition, pixel by pixel: the max over the pixel's 7×7 window, thresholded.
    fn naive(image: &[u8], n: usize, attention: &[u8], threshold: u8) -> Vec<u8> {
        let mut out = vec![0u8; n * n * 3];
        for r in 0..n {
            for c in 0..n {
                let (wr, wc) = ((r * 4) / n, (c * 4) / n);
                let mut m = 0u8;
                for i in 0..7 {
                    for j in 0..7 {
                        m = m.max(attention[(wr * 7 + i) * 28 + wc * 7 + j]);
                    }
                }
                let keep = if m >= threshold { 1 } else { 0 };
                for k in 0..3 {
                    out[(r * n + c) * 3 + k] = image[(r * n + c) * 3 + k] * keep;
                }
            }
        }
        out
    }

    #[test]
    fn task_focused_frame_matches_a_naive_loop() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for &n in &[64usize, 32, 50] {
            for _ in 0..20 {
                let image: Vec<u8> = (0..n * n * 3).map(|_| rng.random()).collect();
                // Sparse blobs, so that some windows are empty and others not.
                let mut att = vec![0u8; CELLS];
                for _ in 0..rng.random_range(0..6) {
                    att[rng.random_range(0..CELLS)] = rng.random();
                }
                let t = rng.random_range(1..=255);
                assert_eq!(task_focused(&image, n, &att, t), naive(&image, n, &att, t));
            }
        }
    }

    #[test]
    fn an_empty_segmentation_masks_everything() {
        let image = vec![200u8; 64 * 64 * 3];
        assert!(task_focused(&image, 64, &[0u8; CELLS], 1).iter().all(|&v| v == 0));
        let full = task_focused(&image, 64, &[255u8; CELLS], 128);
        assert_eq!(full, image);
    }
}
