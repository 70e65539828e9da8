//! The `vaegan_figures` stage kind (`specs/visuomotor.md`, "Outputs": reconstructions, masked
//! and full, as figures): demonstration frames and what each connected `train_vaegan`
//! checkpoint makes of them, as one sheet (`crate::sheet`), a column per frame:
//!
//! | block | rows |
//! |---|---|
//! | demonstration frames | `real frame`: the frame; `teacher-masked`: the frame times the teacher's attention (pooled 7×7 to 4×4, thresholded at 128, upsampled), the masked target of `attention: teacher` |
//! | one per checkpoint, captioned with its label, GAN variant and iterations | `channels 0–2 (masked)` and `channels 3–5 (full)`: G(μ, command), the posterior mean μ of E(frame, command) through the generator, both in evaluation mode |
//!
//! Frames are picked deterministically, spread over the demonstrations and over time: frame k
//! of `frames` comes from demonstration ⌊k·D/frames⌋ of the D (in `demo_id` order), at position
//! ⌊(2k + 1)·L/(2·frames)⌋ of its L frames, so that time runs from early to late across the
//! sheet; a frame picked twice (tiny tables) is drawn once. Every image is upscaled by `scale`
//! and copied pixel for pixel, so a cell holds exactly the frame's or the generator's colors
//! (`(v + 1)·127.5`, rounded).
//!
//! A checkpoint does not record the `attention` it was trained with: under `attention: none` its
//! channels 0–2 learned the frame itself, not the masked frame. Their rows are labeled by the
//! channels for that reason; say which it was in `labels`.

use std::collections::BTreeMap;

use candle_core::Device;
use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use visuomotor::model::vaegan::data::FrameSet;
use visuomotor::model::vaegan::VaeGan;

use super::demos::{DemosView, DEMOS};
use super::train_vaegan::{to_frame_set, AttentionName};
use crate::artifacts::{CHECKPOINT, FIGURE};
use crate::figure::{named_order, Drawing};
use crate::sheet::{Block, Row, Sheet};

/// The `vaegan_figures` kind.
pub struct VaeGanFigures;

/// The `with:` block of `vaegan_figures`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct VaeGanFiguresParams {
    /// How many frames (columns), spread over the demonstrations and over time.
    pub frames: usize,
    /// Integer upscaling of the frames (nearest neighbour).
    pub scale: u32,
    /// Title above the sheet; empty for none.
    pub title: String,
    /// Checkpoints drawn first, in this order; the others follow in name order.
    pub order: Vec<String>,
    /// Captions by checkpoint name, e.g. `{ none: "sagan, attention: none" }`; default: the name.
    pub labels: BTreeMap<String, String>,
}

impl Default for VaeGanFiguresParams {
    fn default() -> Self {
        Self {
            frames: 8,
            scale: 3,
            title: String::new(),
            order: Vec::new(),
            labels: BTreeMap::new(),
        }
    }
}

const MAX_FRAMES: usize = 64;
const MAX_SCALE: u32 = 16;

/// The row labels of the sheet: the frames, the teacher-masked frames, and each checkpoint's
/// two outputs.
pub const REAL: &str = "real frame";
pub const MASKED: &str = "teacher-masked";
pub const OUT_MASKED: &str = "channels 0–2 (masked)";
pub const OUT_FULL: &str = "channels 3–5 (full)";

impl StageKind for VaeGanFigures {
    type Params = VaeGanFiguresParams;
    const KIND: &'static str = "vaegan_figures";
    const VERSION: u32 = 1;
    const DOC: &'static str = "reconstructions of demonstration frames by VAE-GAN checkpoints: \
        real and teacher-masked frames over each checkpoint's masked and full output (PNG)";
    const INPUTS: &'static [Port] = &[
        Port::new("demos", DEMOS, "the demonstrations whose frames are reconstructed"),
        Port::variadic(
            "checkpoints",
            CHECKPOINT,
            "train_vaegan checkpoints, any number; the name each is connected under labels it",
        ),
    ];
    const OUTPUTS: &'static [Port] = &[Port::new(
        "reconstructions",
        FIGURE,
        "real and teacher-masked frames over each checkpoint's reconstructions, as PNG",
    )];

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        if !(1..=MAX_FRAMES).contains(&p.frames) {
            return Err(ParamError::new(
                "frames",
                format!("must be between 1 and {MAX_FRAMES}, got {}", p.frames),
            ));
        }
        if !(1..=MAX_SCALE).contains(&p.scale) {
            return Err(ParamError::new(
                "scale",
                format!("must be between 1 and {MAX_SCALE}, got {}", p.scale),
            ));
        }
        Ok(())
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let view = DemosView::new(ctx.table("demos")?)
            .map_err(|e| StageError::bad_input("demos", e.to_string()))?;
        let set = to_frame_set(&view, AttentionName::Teacher)
            .map_err(|e| StageError::bad_input("demos", e))?;
        let rows = pick_frames(&view, p.frames);
        let connected: Vec<&str> = ctx.inputs().map(|(n, _)| n).filter(|n| *n != "demos").collect();
        let names = named_order(&connected, &p.order, &p.labels, "checkpoint")?;
        let mut outputs = Vec::with_capacity(names.len());
        for name in names {
            let (caption, masked, full) = reconstructions(ctx, name, &set, &rows)?;
            let label = p.labels.get(name).map_or(name, String::as_str);
            outputs.push((format!("{label} ({caption})"), masked, full));
        }
        let size = 3 * set.resolution * set.resolution;
        let columns = rows.iter().map(|&r| format!("demo {} t {}", view.demo_id(r), view.t(r)));
        let mut blocks = vec![Block {
            caption: "demonstration frames".to_string(),
            columns: columns.collect(),
            rows: vec![
                Row { label: REAL.to_string(), cells: images(&set.images, size, &rows) },
                Row { label: MASKED.to_string(), cells: images(&set.masked, size, &rows) },
            ],
        }];
        let all: Vec<usize> = (0..rows.len()).collect();
        for (caption, masked, full) in &outputs {
            blocks.push(Block {
                caption: caption.clone(),
                columns: Vec::new(),
                rows: vec![
                    Row { label: OUT_MASKED.to_string(), cells: images(masked, size, &all) },
                    Row { label: OUT_FULL.to_string(), cells: images(full, size, &all) },
                ],
            });
        }
        let sheet = Sheet { title: p.title.clone(), n: set.resolution, scale: p.scale, blocks };
        Ok(Outputs::from([("reconstructions".to_string(), Artifact::File(sheet.png()?))]))
    }
}

/// The rows of the frames to draw, `count` of them spread over the demonstrations and over
/// time (see the module documentation), in column order.
pub fn pick_frames(view: &DemosView, count: usize) -> Vec<usize> {
    let mut by_demo: BTreeMap<u32, Vec<(u16, usize)>> = BTreeMap::new();
    for row in 0..view.len() {
        by_demo.entry(view.demo_id(row)).or_default().push((view.t(row), row));
    }
    let demos: Vec<Vec<(u16, usize)>> = by_demo
        .into_values()
        .map(|mut frames| {
            frames.sort_unstable();
            frames
        })
        .collect();
    let mut rows = Vec::with_capacity(count);
    if demos.is_empty() {
        return rows;
    }
    for k in 0..count {
        let frames = &demos[k * demos.len() / count];
        let (_, row) = frames[(2 * k + 1) * frames.len() / (2 * count)];
        if !rows.contains(&row) {
            rows.push(row);
        }
    }
    rows
}

/// The images at `indices` of `pixels`, images of `size` bytes one after the other, as cells.
fn images<'a>(pixels: &'a [u8], size: usize, indices: &[usize]) -> Vec<Option<&'a [u8]>> {
    indices.iter().map(|&k| Some(&pixels[k * size..(k + 1) * size])).collect()
}

/// The checkpoint connected under `name`: its caption (variant and iterations), and the masked
/// and full reconstructions of the frames at `rows` of `set` (8-bit HWC, one after the other).
fn reconstructions(
    ctx: &Context,
    name: &str,
    set: &FrameSet,
    rows: &[usize],
) -> Result<(String, Vec<u8>, Vec<u8>), StageError> {
    let bad = |message: String| StageError::bad_input(name, message);
    let Some(bytes) = ctx.optional_file(name) else {
        return Err(bad("expected a train_vaegan checkpoint, got a table".to_string()));
    };
    let device = Device::Cpu;
    let mut model = VaeGan::from_bytes(bytes, &device).map_err(|e| bad(e.to_string()))?;
    if model.config.resolution != set.resolution {
        return Err(bad(format!(
            "a model of {0}×{0} frames for demos of {1}×{1}",
            model.config.resolution, set.resolution
        )));
    }
    let (objects, colours) = (model.config.objects, model.config.colours);
    let mut drawn = || -> candle_core::Result<(Vec<u8>, Vec<u8>)> {
        let batch = set.batch(rows, objects, colours, &device)?;
        let (masked, full) = VaeGan::split(&model.reconstruct(&batch)?)?;
        Ok((FrameSet::to_pixels(&masked)?, FrameSet::to_pixels(&full)?))
    };
    let (masked, full) = drawn().map_err(|e| StageError::failed(format!("`{name}`: {e}")))?;
    let caption = format!("{}, {} iterations", model.config.gan.name(), model.step);
    Ok((caption, masked, full))
}

#[cfg(test)]
mod tests;
