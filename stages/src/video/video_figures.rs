//! The `video_figures` stage kind: the figures of `specs/video.md` ("Evaluation") from the
//! `metrics`, `predictions` and `frames` of the test sequences.
//!
//! | port | figure |
//! |---|---|
//! | `curves`, `curves_svg` | SSIM and PSNR per predicted step (the seed's figures 4 and 7), probe `true`: one row of two panels per split, one line per model, `identity` dashed in gray |
//! | `strips` | per sequence, the ground truth over each model's predictions (probe `true`): the context frame, then one column per predicted step |
//! | `probes` | the same for `probe_model` under each of its probes (`true`, `reversed`, `double`: the seed's figures 5 and 6), truth on top; a note instead when it has no predictions or none of another probe than `true` |
//! | `gif` | the strips animated: frame k shows, for every sequence, the truth and each model at step k side by side |
//!
//! Images are upscaled by `scale` with nearest neighbour and copied pixel for pixel, so a cell
//! of a PNG holds exactly the frame's colors. Every model of a strip must predict the same frame
//! `t` at each step from the same context frame (one `predict_video` run does); models predicted
//! from other contexts belong in a `video_figures` stage of their own. A model without a
//! prediction at some step leaves a gray cell. The GIF has a palette per frame: the exact colors
//! where a frame has at most 256, else NeuQuant's (fixed speed), so its bytes are deterministic.

mod curves;

use std::collections::{BTreeMap, BTreeSet};

use arrow::array::{Array, ArrayRef, AsArray};
use arrow::datatypes::{Float64Type, UInt16Type};
use arrow::record_batch::RecordBatch;
use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::frames::{FramesView, FRAMES};
use super::metrics::{MetricRow, METRICS};
use super::predictions::{PredictionsView, PREDICTIONS};
use crate::artifacts::{FIGURE, GIF, SVG};
use crate::figure::Drawing;
use crate::sheet::{self, Block, Notice, Row, Sheet};

/// The `video_figures` kind.
pub struct VideoFigures;

/// The `with:` block of `video_figures`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct VideoFiguresParams {
    /// Title above every figure; empty for none.
    pub title: String,
    /// The sequences (`seq_id`s) of the strips, probes and GIF, in this order; empty for the
    /// first three (smallest ids) with predictions of probe `true` (of `split`, when set).
    pub sequences: Vec<u32>,
    /// Integer upscaling of the frames in strips, probes and GIF (nearest neighbour).
    pub scale: u32,
    /// The model whose probes (true, reversed and doubled actions) the `probes` figure shows.
    pub probe_model: String,
    /// Delay between the GIF's frames in milliseconds (GIF stores it in units of 10 ms).
    pub frame_delay_ms: u32,
    /// Only this split: the curves of its metrics, and the default sequences from it; default
    /// every split.
    pub split: Option<String>,
}

impl Default for VideoFiguresParams {
    fn default() -> Self {
        Self {
            title: String::new(),
            sequences: Vec::new(),
            scale: 2,
            probe_model: "single_dna".to_string(),
            frame_delay_ms: 300,
            split: None,
        }
    }
}

/// How many sequences are drawn when `sequences` is empty.
pub const DEFAULT_SEQUENCES: usize = 3;
const MAX_SCALE: u32 = 16;
const MIN_DELAY_MS: u32 = 20;
const MAX_DELAY_MS: u32 = 60_000;
/// The probes in the order of their rows; other probes follow in name order.
const PROBE_ORDER: [&str; 3] = ["true", "reversed", "double"];

impl StageKind for VideoFigures {
    type Params = VideoFiguresParams;
    const KIND: &'static str = "video_figures";
    const VERSION: u32 = 1;
    const DOC: &'static str = "the video-prediction figures: SSIM and PSNR per step (PNG and \
        SVG), prediction strips of ground truth over each model, the single-frame model under \
        each probe, and the strips as an animated GIF";
    const INPUTS: &'static [Port] = &[
        Port::new("metrics", METRICS, "PSNR and SSIM per model and step (video_metrics)"),
        Port::new("frames", FRAMES, "the true frames the predictions are of (push_sim)"),
        Port::variadic(
            "predictions",
            PREDICTIONS,
            "predicted frames (predict_video), any number under names of your choosing",
        ),
    ];
    const OUTPUTS: &'static [Port] = &[
        Port::new("curves", FIGURE, "SSIM and PSNR per step, one line per model, as PNG"),
        Port::new("curves_svg", SVG, "the same curves as SVG"),
        Port::new("strips", FIGURE, "ground truth over each model's predictions, per sequence"),
        Port::new("probes", FIGURE, "probe_model under true, reversed and doubled actions"),
        Port::new("gif", GIF, "the strips animated, one GIF frame per step, looping"),
    ];

    fn validate(params: &VideoFiguresParams) -> Result<(), ParamError> {
        if !(1..=MAX_SCALE).contains(&params.scale) {
            return Err(ParamError::new(
                "scale",
                format!("must be between 1 and {MAX_SCALE}, got {}", params.scale),
            ));
        }
        if !(MIN_DELAY_MS..=MAX_DELAY_MS).contains(&params.frame_delay_ms) {
            return Err(ParamError::new(
                "frame_delay_ms",
                format!(
                    "must be between {MIN_DELAY_MS} and {MAX_DELAY_MS} ms, got {}",
                    params.frame_delay_ms
                ),
            ));
        }
        if params.probe_model.is_empty() {
            return Err(ParamError::new("probe_model", "must name a model"));
        }
        Ok(())
    }

    fn run(params: &VideoFiguresParams, ctx: &Context) -> Result<Outputs, StageError> {
        let metrics = read_metrics(ctx.table("metrics")?)?;
        let names: Vec<String> = ctx
            .inputs()
            .map(|(n, _)| n.to_string())
            .filter(|n| n != "metrics" && n != "frames")
            .collect();
        let mut tables = Vec::with_capacity(names.len());
        for name in &names {
            tables.push(ctx.table(name)?);
        }
        let first = tables.first().ok_or(StageError::MissingInput("predictions".into()))?;
        let joined = arrow::compute::concat_batches(&first.schema(), tables.iter().copied())
            .map_err(|e| {
                StageError::bad_input(
                    names.join(", "),
                    format!("the predictions inputs do not share one schema: {e}"),
                )
            })?;
        let preds = PredictionsView::new(&joined)
            .map_err(|e| StageError::bad_input("predictions", e.to_string()))?;
        let frames = FramesView::new(ctx.table("frames")?)
            .map_err(|e| StageError::bad_input("frames", e.to_string()))?;
        if preds.resolution != frames.resolution {
            return Err(StageError::bad_input(
                "predictions",
                format!(
                    "images are {0}x{0} but the frames are {1}x{1}",
                    preds.resolution, frames.resolution
                ),
            ));
        }
        let curves = curves::Curves::new(&metrics, params)?;
        let index = Index::new(&preds, &frames)?;
        let sequences = index.sequences(params)?;
        let model_rows: Vec<RowSpec> =
            index.models("true").into_iter().map(|m| (m.to_string(), m, "true")).collect();
        let strips = sequences
            .iter()
            .map(|&seq| index.strip(seq, &model_rows))
            .collect::<Result<Vec<_>, _>>()?;
        let n = frames.resolution;
        let strips_sheet = strips_sheet(&params.title, n, params.scale, &strips);
        let probes_png = probes_figure(&index, &sequences, params)?;
        let gif_frames = gif_sheets(&params.title, n, params.scale, &strips);
        let delay = ((params.frame_delay_ms + 5) / 10) as u16;
        Ok(Outputs::from([
            ("curves".to_string(), Artifact::File(curves.png()?)),
            ("curves_svg".to_string(), Artifact::File(curves.svg()?.into_bytes())),
            ("strips".to_string(), Artifact::File(strips_sheet.png()?)),
            ("probes".to_string(), Artifact::File(probes_png)),
            ("gif".to_string(), Artifact::File(sheet::gif(&gif_frames, delay)?)),
        ]))
    }
}

/// Reads the metrics table: the columns the curves need, by name.
fn read_metrics(batch: &RecordBatch) -> Result<Vec<MetricRow>, StageError> {
    let bad = |message: String| StageError::bad_input("metrics", message);
    let col = |name: &str| {
        batch.column_by_name(name).ok_or_else(|| bad(format!("missing column `{name}`")))
    };
    let wrong = |name: &str, c: &ArrayRef, expected: &str| {
        bad(format!("column `{name}` has type {}, expected {expected}", c.data_type()))
    };
    let string = |name: &str| {
        let c = col(name)?;
        c.as_string_opt::<i32>().ok_or_else(|| wrong(name, c, "Utf8"))
    };
    let float = |name: &str| {
        let c = col(name)?;
        c.as_primitive_opt::<Float64Type>().ok_or_else(|| wrong(name, c, "Float64"))
    };
    let (model, probe, split) = (string("model")?, string("probe")?, string("split")?);
    let c = col("step")?;
    let step = c.as_primitive_opt::<UInt16Type>().ok_or_else(|| wrong("step", c, "UInt16"))?;
    let (psnr, ssim) = (float("psnr")?, float("ssim")?);
    if batch.num_rows() == 0 {
        return Err(bad("the metrics table has no rows: nothing to draw".to_string()));
    }
    let columns: [&dyn Array; 6] = [model, probe, split, step, psnr, ssim];
    (0..batch.num_rows())
        .map(|row| {
            if columns.iter().any(|c| c.is_null(row)) {
                return Err(bad(format!("row {row}: null value")));
            }
            Ok(MetricRow {
                model: model.value(row).to_string(),
                probe: probe.value(row).to_string(),
                split: split.value(row).to_string(),
                step: step.value(row),
                psnr: psnr.value(row),
                ssim: ssim.value(row),
                n: 0,
            })
        })
        .collect()
}

/// A row of a strip: its label, and the model and probe whose predictions it shows.
type RowSpec<'a> = (String, &'a str, &'a str);

/// The predictions by sequence, model and probe, then step.
struct Index<'a> {
    preds: &'a PredictionsView<'a>,
    frames: &'a FramesView<'a>,
    rows: BTreeMap<(u32, &'a str, &'a str), BTreeMap<u16, usize>>,
}

/// One sequence's strip: the context frame and the true frame of each predicted step, over the
/// rows' predictions.
struct Strip<'a> {
    seq_id: u32,
    context_t: u16,
    context: &'a [u8],
    /// The predicted steps in order: (step, t, the true frame).
    steps: Vec<(u16, u16, &'a [u8])>,
    /// Label, and per step of `steps` the prediction where there is one.
    rows: Vec<(String, Vec<Option<&'a [u8]>>)>,
}

impl<'a> Index<'a> {
    fn new(preds: &'a PredictionsView<'a>, frames: &'a FramesView<'a>) -> Result<Self, StageError> {
        let mut rows: BTreeMap<_, BTreeMap<u16, usize>> = BTreeMap::new();
        for row in 0..preds.len() {
            let key = (preds.seq_id.value(row), preds.model.value(row), preds.probe.value(row));
            let step = preds.step.value(row);
            if rows.entry(key).or_default().insert(step, row).is_some() {
                return Err(StageError::bad_input(
                    "predictions",
                    format!(
                        "two predictions of model `{}`, probe `{}`, seq_id {}, step {step}",
                        key.1, key.2, key.0
                    ),
                ));
            }
        }
        Ok(Self { preds, frames, rows })
    }

    /// The models with predictions of `probe`, in name order.
    fn models(&self, probe: &str) -> Vec<&'a str> {
        let set: BTreeSet<&str> = self.rows.keys().filter(|k| k.2 == probe).map(|k| k.1).collect();
        set.into_iter().collect()
    }

    /// The probes of `model`, in [`PROBE_ORDER`] and then name order.
    fn probes(&self, model: &str) -> Vec<&'a str> {
        let set: BTreeSet<&str> = self.rows.keys().filter(|k| k.1 == model).map(|k| k.2).collect();
        let mut probes: Vec<&str> =
            PROBE_ORDER.iter().filter_map(|p| set.get(p).copied()).collect();
        probes.extend(set.iter().filter(|p| !PROBE_ORDER.contains(*p)));
        probes
    }

    /// The sequences to draw: the parameter's, each checked, or the first few present.
    fn sequences(&self, params: &VideoFiguresParams) -> Result<Vec<u32>, StageError> {
        let present: BTreeSet<u32> =
            self.rows.keys().filter(|k| k.2 == "true").map(|k| k.0).collect();
        if !params.sequences.is_empty() {
            if let Some(missing) = params.sequences.iter().find(|s| !present.contains(s)) {
                return Err(StageError::bad_input(
                    "predictions",
                    format!(
                        "sequence {missing} (parameter `sequences`) has no predictions of probe \
                         `true` (sequences: {})",
                        list(present.iter())
                    ),
                ));
            }
            return Ok(params.sequences.clone());
        }
        let of_split = |seq: &u32| match &params.split {
            None => true,
            Some(split) => self.split_of(*seq).is_some_and(|s| s == split.as_str()),
        };
        let chosen: Vec<u32> =
            present.iter().copied().filter(of_split).take(DEFAULT_SEQUENCES).collect();
        if chosen.is_empty() {
            let which =
                params.split.as_ref().map(|s| format!(" of split `{s}`")).unwrap_or_default();
            return Err(StageError::bad_input(
                "predictions",
                format!("no predictions of probe `true`{which}: no sequence to draw"),
            ));
        }
        Ok(chosen)
    }

    /// The split of a sequence, from the frame its first prediction starts from.
    fn split_of(&self, seq: u32) -> Option<&'a str> {
        let (_, steps) = self.rows.range((seq, "", "")..).next().filter(|(k, _)| k.0 == seq)?;
        let row = *steps.values().next()?;
        let frame = self.frames.row(seq, self.preds.context_t.value(row))?;
        Some(self.frames.split(frame))
    }

    /// The strip of `seq` with one row per spec.
    fn strip(&self, seq: u32, specs: &[RowSpec<'a>]) -> Result<Strip<'a>, StageError> {
        let inconsistent = |message: String| StageError::bad_input("predictions", message);
        // step → (context_t, t, the model that fixed them)
        let mut steps: BTreeMap<u16, (u16, u16, &str)> = BTreeMap::new();
        for (_, model, probe) in specs {
            for (&step, &row) in self.rows.get(&(seq, *model, *probe)).into_iter().flatten() {
                let here = (self.preds.context_t.value(row), self.preds.t.value(row));
                let (ctx_t, t, first) = *steps.entry(step).or_insert((here.0, here.1, *model));
                if (ctx_t, t) != here {
                    return Err(inconsistent(format!(
                        "seq_id {seq}, step {step}: `{first}` predicts t {t} from t {ctx_t} but \
                         `{model}` predicts t {} from t {}; draw them in separate video_figures \
                         stages",
                        here.1, here.0
                    )));
                }
            }
        }
        let contexts: BTreeSet<u16> = steps.values().map(|v| v.0).collect();
        let Some(&context_t) = contexts.first() else {
            return Err(StageError::failed(format!(
                "seq_id {seq} has no predictions to draw: this is a bug in pipeline"
            )));
        };
        if contexts.len() > 1 {
            return Err(inconsistent(format!(
                "seq_id {seq}: the predictions start from several context frames (t {}); draw \
                 them in separate video_figures stages",
                list(contexts.iter())
            )));
        }
        let frame = |t: u16, what: &str| {
            let row = self.frames.row(seq, t).ok_or_else(|| {
                StageError::bad_input(
                    "frames",
                    format!("no frame (seq_id {seq}, t {t}), the {what} of the predictions"),
                )
            })?;
            Ok::<_, StageError>(self.frames.image(row))
        };
        let context = frame(context_t, "context frame")?;
        let steps = steps
            .iter()
            .map(|(&step, &(_, t, _))| Ok((step, t, frame(t, "true frame")?)))
            .collect::<Result<Vec<_>, StageError>>()?;
        let rows = specs
            .iter()
            .map(|(label, model, probe)| {
                let by_step = self.rows.get(&(seq, *model, *probe));
                let cells = steps
                    .iter()
                    .map(|(step, _, _)| {
                        by_step.and_then(|m| m.get(step)).map(|&row| self.preds.image.value(row))
                    })
                    .collect();
                (label.clone(), cells)
            })
            .collect();
        Ok(Strip { seq_id: seq, context_t, context, steps, rows })
    }
}

/// `values` as "a, b, c".
fn list<T: ToString>(values: impl Iterator<Item = T>) -> String {
    values.map(|v| v.to_string()).collect::<Vec<_>>().join(", ")
}

/// The label of the truth rows.
const TRUTH: &str = "ground truth";

/// A strip as a block: a row of truth over the strip's rows, the context frame first.
fn block<'a>(strip: &Strip<'a>, caption: String) -> Block<'a> {
    let mut columns = vec![format!("t {} (context)", strip.context_t)];
    columns.extend(strip.steps.iter().map(|(step, t, _)| format!("step {step}: t {t}")));
    let truth = std::iter::once(Some(strip.context)).chain(strip.steps.iter().map(|s| Some(s.2)));
    let mut rows = vec![Row { label: TRUTH.to_string(), cells: truth.collect() }];
    for (label, cells) in &strip.rows {
        let cells = std::iter::once(Some(strip.context)).chain(cells.iter().copied()).collect();
        rows.push(Row { label: label.clone(), cells });
    }
    Block { caption, columns, rows }
}

fn strips_sheet<'a>(title: &str, n: usize, scale: u32, strips: &[Strip<'a>]) -> Sheet<'a> {
    let blocks = strips.iter().map(|s| block(s, format!("sequence {}", s.seq_id))).collect();
    Sheet { title: title.to_string(), n, scale, blocks }
}

/// Why the probes figure has nothing to compare, if so: `model` has no predictions, or only of
/// probe `true`.
fn probes_message(index: &Index, model: &str) -> Option<String> {
    let probes = index.probes(model);
    if probes.is_empty() {
        let models: BTreeSet<&str> = index.rows.keys().map(|k| k.1).collect();
        Some(format!(
            "no predictions of model `{model}` (models: {}): no probes to show",
            list(models.iter())
        ))
    } else if probes.iter().all(|&p| p == "true") {
        Some(format!(
            "the predictions of `{model}` have no other probe than `true`: no reversed or \
             doubled actions to show"
        ))
    } else {
        None
    }
}

/// The probes figure: per sequence, the truth over `probe_model` under each probe; a note when
/// there is nothing to compare.
fn probes_figure(
    index: &Index,
    sequences: &[u32],
    params: &VideoFiguresParams,
) -> Result<Vec<u8>, StageError> {
    let model = params.probe_model.as_str();
    if let Some(message) = probes_message(index, model) {
        return Notice { title: params.title.clone(), message }.png();
    }
    let probes = index.probes(model);
    let specs: Vec<RowSpec> = probes.iter().map(|&p| (format!("{model}, {p}"), model, p)).collect();
    let mut blocks = Vec::new();
    for &seq in sequences {
        if !probes.iter().any(|&p| index.rows.contains_key(&(seq, model, p))) {
            continue;
        }
        let strip = index.strip(seq, &specs)?;
        blocks.push(block(&strip, format!("sequence {}: {model} under each probe", seq)));
    }
    if blocks.is_empty() {
        let message = format!(
            "`{model}` has no predictions of the sequences drawn ({})",
            list(sequences.iter())
        );
        return Notice { title: params.title.clone(), message }.png();
    }
    let n = index.frames.resolution;
    Sheet { title: params.title.clone(), n, scale: params.scale, blocks }.png()
}

/// The GIF's frames: frame k shows, per sequence (rows), the truth and every model at the
/// strips' k-th step (columns).
fn gif_sheets<'a>(title: &str, n: usize, scale: u32, strips: &[Strip<'a>]) -> Vec<Sheet<'a>> {
    let frames = strips.iter().map(|s| s.steps.len()).max().unwrap_or(0);
    let labels: Vec<String> = strips
        .first()
        .map(|s| s.rows.iter().map(|(label, _)| label.clone()).collect())
        .unwrap_or_default();
    (0..frames)
        .map(|k| {
            let mut columns = vec![TRUTH.to_string()];
            columns.extend(labels.iter().cloned());
            let rows = strips
                .iter()
                .map(|s| match s.steps.get(k) {
                    Some(&(step, t, truth)) => Row {
                        label: format!("seq {}, step {step}: t {t}", s.seq_id),
                        cells: std::iter::once(Some(truth))
                            .chain(s.rows.iter().map(|(_, cells)| cells[k]))
                            .collect(),
                    },
                    None => Row {
                        label: format!("seq {}", s.seq_id),
                        cells: vec![None; labels.len() + 1],
                    },
                })
                .collect();
            let caption = format!("step {}", k + 1);
            Sheet {
                title: title.to_string(),
                n,
                scale,
                blocks: vec![Block { caption, columns, rows }],
            }
        })
        .collect()
}

#[cfg(test)]
mod tests;
