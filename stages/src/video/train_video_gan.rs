//! The `train_video_gan` stage kind: trains one of the video GANs of `video::model` (the
//! single-frame DNA GAN, the multi-frame CDNA or DNA GAN; `specs/video.md`, "Models" and
//! "Losses and optimization") on a `frames` table, from scratch or resumed from a checkpoint.
//!
//! Loss weights and learning rates left out take the spec's values for the model (single
//! frame: Adam 1e-3, λ_adv 1, λ_lp 0.05, p 1, λ_state 1; multi-frame: Adam 2e-4, λ_adv = λ_lp
//! = 1, p 2). `adv: 0` is the "L2" ablation: the generator trains on its pixel (and state) loss
//! alone and the discriminator is not trained. Resuming with `iterations: N` runs N more.
//!
//! The log table (artifact `log`, so `training_curves` draws it) has one row per iteration:
//!
//! | column | type | content |
//! |---|---|---|
//! | `iteration` | `uint64` | iterations done after this row's |
//! | `loss_g` | `float64` | the generator's whole loss |
//! | `loss_lp` | `float64` | mean \|G − y\|ᵖ over every predicted pixel |
//! | `loss_state` | `float64`, nullable | mean squared error of the predicted state (single-frame) |
//! | `loss_adv` | `float64`, nullable | BCE(D(G), 1) (null without a discriminator) |
//! | `loss_d` | `float64`, nullable | BCE(D(y), 0.9) + BCE(D(G), 0) |
//! | `d_real`, `d_fake` | `float64`, nullable | mean D output on the true and predicted future |

use std::sync::Arc;

use arrow::array::{ArrayRef, AsArray, Float64Array, UInt64Array};
use arrow::datatypes::{DataType, Field, Float64Type, Schema, UInt64Type};
use arrow::record_batch::RecordBatch;
use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use train::driver::Training;
use video::model::trainer::{Checkpoint, LogRow, TrainConfig, VideoTrainer};
use video::model::{Architecture, ModelKind};

use super::frames::FRAMES;
use super::sequences;
use crate::artifacts::{CHECKPOINT, LOG};
use crate::training::{log_from_parquet, log_to_parquet, DeviceKind, EngineHost};

/// The `train_video_gan` kind.
pub struct TrainVideoGan;

/// The model families, as pipelines name them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ModelName {
    /// One frame in, the next out (two raw frames later), with a state head.
    #[default]
    SingleDna,
    /// Two context frames, four predicted by CDNA kernels and masks.
    MultiCdna,
    /// Two context frames, four predicted by per-pixel DNA.
    MultiDna,
}

impl ModelName {
    pub fn kind(self) -> ModelKind {
        match self {
            ModelName::SingleDna => ModelKind::SingleDna,
            ModelName::MultiCdna => ModelKind::MultiCdna,
            ModelName::MultiDna => ModelKind::MultiDna,
        }
    }
}

/// The `with:` block of `train_video_gan`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TrainVideoGanParams {
    /// `single_dna`, `multi_cdna` or `multi_dna`.
    pub model: ModelName,
    /// Training iterations (more iterations when resuming).
    pub iterations: u64,
    /// Clips per batch.
    pub batch_size: usize,
    /// λ_adv, the weight of the adversarial loss; 0 is the "L2" ablation (no discriminator).
    /// Default: 1.
    pub adv: Option<f64>,
    /// λ_lp, the weight of the pixel loss (default: 0.05 single-frame, 1 multi-frame).
    pub lp: Option<f64>,
    /// p of the pixel loss mean |G − y|ᵖ, 1 or 2 (default: 1 single-frame, 2 multi-frame).
    pub p: Option<u32>,
    /// λ_state, the weight of the state loss (single-frame; default 1).
    pub state: Option<f64>,
    /// Adam learning rates, β₁ = 0.5 (default: 1e-3 single-frame, 2e-4 multi-frame).
    pub lr_g: Option<f64>,
    pub lr_d: Option<f64>,
    /// The discriminator's weights are clipped to ±clip after each of its steps (0: never).
    pub clip: f64,
    /// Raw frames between two frames of a training clip.
    pub frame_step: usize,
    /// Channel multiplier: a layer the spec gives c channels has max(1, round(c·width)).
    pub width: f64,
    /// Taps per side of the DNA transform (default: 5 single-frame, 10 multi-frame DNA).
    pub dna_k: Option<usize>,
    /// CDNA kernels and their side (multi_cdna).
    pub cdna_kernels: usize,
    pub cdna_k: usize,
    /// `cpu` or `cuda`.
    pub device: DeviceKind,
}

impl Default for TrainVideoGanParams {
    fn default() -> Self {
        Self {
            model: ModelName::SingleDna,
            iterations: 1000,
            batch_size: 16,
            adv: None,
            lp: None,
            p: None,
            state: None,
            lr_g: None,
            lr_d: None,
            clip: 0.01,
            frame_step: 2,
            width: 1.0,
            dna_k: None,
            cdna_kernels: 10,
            cdna_k: 10,
            device: DeviceKind::Cpu,
        }
    }
}

impl TrainVideoGanParams {
    pub fn architecture(&self) -> Architecture {
        let spec = Architecture::spec(self.model.kind());
        Architecture {
            width: self.width,
            dna_k: self.dna_k.unwrap_or(spec.dna_k),
            cdna_kernels: self.cdna_kernels,
            cdna_k: self.cdna_k,
            ..spec
        }
    }

    pub fn config(&self) -> TrainConfig {
        let spec = TrainConfig::spec(self.model.kind());
        TrainConfig {
            batch_size: self.batch_size,
            lr_g: self.lr_g.unwrap_or(spec.lr_g),
            lr_d: self.lr_d.unwrap_or(spec.lr_d),
            adv: self.adv.unwrap_or(spec.adv),
            lp: self.lp.unwrap_or(spec.lp),
            p: self.p.unwrap_or(spec.p),
            state: self.state.unwrap_or(spec.state),
            clip: self.clip,
            frame_step: self.frame_step,
        }
    }
}

impl StageKind for TrainVideoGan {
    type Params = TrainVideoGanParams;
    const KIND: &'static str = "train_video_gan";
    const VERSION: u32 = 1;
    const DOC: &'static str = "trains a video-prediction GAN (single_dna, multi_cdna, multi_dna) on pushing videos (optionally resumed from a checkpoint)";
    const INPUTS: &'static [Port] = &[
        Port::new("frames", FRAMES, "the training videos (push_sim)"),
        Port::optional("resume", CHECKPOINT, "a checkpoint to continue from"),
    ];
    const OUTPUTS: &'static [Port] = &[
        Port::new(
            "checkpoint",
            CHECKPOINT,
            "weights, batch-norm statistics, Adam state, iteration",
        ),
        Port::new("log", LOG, "one row per iteration: losses and mean D outputs"),
    ];

    fn needs(p: &Self::Params) -> engine::Needs {
        p.device.needs()
    }

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        if p.batch_size == 0 {
            return Err(ParamError::new("batch_size", "must be positive"));
        }
        let c = p.config();
        for (name, v) in [("lr_g", c.lr_g), ("lr_d", c.lr_d)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ParamError::new(name, "must be a positive number"));
            }
        }
        for (name, v) in [("adv", c.adv), ("lp", c.lp), ("state", c.state), ("clip", c.clip)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ParamError::new(name, "must be a finite number ≥ 0"));
            }
        }
        if !matches!(c.p, 1 | 2) {
            return Err(ParamError::new("p", "must be 1 or 2"));
        }
        if p.frame_step == 0 {
            return Err(ParamError::new("frame_step", "must be positive"));
        }
        if let Err(e) = p.architecture().check() {
            let path = if e.starts_with("width") { "width" } else { "dna_k" };
            return Err(ParamError::new(path, e));
        }
        p.device.validate("device")
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let data = sequences(ctx, "frames")?;
        let arch = p.architecture();
        let config = p.config();
        let device = p.device.device()?;
        let mut trainer = match ctx.optional_file("resume") {
            Some(bytes) => {
                let ck = Checkpoint::from_bytes(bytes)
                    .map_err(|e| StageError::bad_input("resume", e.to_string()))?;
                if ck.architecture != arch {
                    return Err(StageError::bad_input(
                        "resume",
                        format!(
                            "the checkpoint's architecture {:?} differs from the requested {:?}",
                            ck.architecture, arch
                        ),
                    ));
                }
                VideoTrainer::from_checkpoint(&ck, ctx.seed(), config, device)
                    .map_err(StageError::other)?
            }
            None => {
                VideoTrainer::new(&arch, ctx.seed(), config, device).map_err(StageError::other)?
            }
        };
        // Refuse data the model cannot train on before the first iteration.
        trainer.draw(&data).map_err(|e| StageError::bad_input("frames", e.to_string()))?;
        let mut run = Run { trainer: &mut trainer, data: &data };
        let rows = train::driver::drive(&mut run, p.iterations, &EngineHost(ctx))?;
        let bytes = trainer.checkpoint().and_then(|c| c.to_bytes()).map_err(StageError::other)?;
        Ok(Outputs::from([
            ("checkpoint".to_string(), Artifact::File(bytes)),
            ("log".to_string(), Artifact::Table(log_table(&rows).map_err(StageError::other)?)),
        ]))
    }
}

/// The log table of `rows` (see the module documentation).
pub fn log_table(rows: &[LogRow]) -> Result<RecordBatch, arrow::error::ArrowError> {
    type Get = fn(&LogRow) -> Option<f64>;
    let columns: [(&str, Get, bool); 7] = [
        ("loss_g", |r| Some(r.loss_g), false),
        ("loss_lp", |r| Some(r.loss_lp), false),
        ("loss_state", |r| r.loss_state, true),
        ("loss_adv", |r| r.loss_adv, true),
        ("loss_d", |r| r.loss_d, true),
        ("d_real", |r| r.d_real, true),
        ("d_fake", |r| r.d_fake, true),
    ];
    let mut fields = vec![Field::new("iteration", DataType::UInt64, false)];
    let mut arrays: Vec<ArrayRef> =
        vec![Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.iteration)))];
    for (name, get, nullable) in columns {
        fields.push(Field::new(name, DataType::Float64, nullable));
        arrays.push(Arc::new(Float64Array::from_iter(rows.iter().map(get))));
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), arrays)
}

/// The rows of a table of [`log_table`].
pub fn log_rows(t: &RecordBatch) -> Result<Vec<LogRow>, String> {
    let want = log_table(&[]).map_err(|e| e.to_string())?;
    if t.schema().fields() != want.schema().fields() {
        return Err("its log has other columns".into());
    }
    let f = |i: usize| -> Vec<Option<f64>> {
        t.column(i).as_primitive::<Float64Type>().iter().collect()
    };
    let iteration = t.column(0).as_primitive::<UInt64Type>().values().to_vec();
    let (g, lp, st, adv, d, dr, df) = (f(1), f(2), f(3), f(4), f(5), f(6), f(7));
    (0..t.num_rows())
        .map(|i| {
            Ok(LogRow {
                iteration: iteration[i],
                loss_g: g[i].ok_or("`loss_g` has a null")?,
                loss_lp: lp[i].ok_or("`loss_lp` has a null")?,
                loss_state: st[i],
                loss_adv: adv[i],
                loss_d: d[i],
                d_real: dr[i],
                d_fake: df[i],
            })
        })
        .collect()
}

/// A trainer on its data as the resumable driver's model: the checkpoint is the state, the
/// log table as Parquet the log.
struct Run<'a> {
    trainer: &'a mut VideoTrainer,
    data: &'a video::model::data::Sequences,
}

impl Training<StageError> for Run<'_> {
    type Row = LogRow;
    type State = Checkpoint;

    fn iteration(&self) -> u64 {
        self.trainer.iteration
    }

    fn step(&mut self) -> Result<LogRow, StageError> {
        self.trainer.train_step(self.data).map_err(StageError::other)
    }

    fn describe(&self, r: &LogRow) -> String {
        let mut text =
            format!("it {} loss_g {:.4} loss_lp {:.4}", r.iteration, r.loss_g, r.loss_lp);
        if let (Some(d), Some(real), Some(fake)) = (r.loss_d, r.d_real, r.d_fake) {
            text.push_str(&format!(" loss_d {d:.4} d_real {real:.3} d_fake {fake:.3}"));
        }
        text
    }

    fn save(&self) -> Result<Vec<u8>, StageError> {
        self.trainer.checkpoint().and_then(|c| c.to_bytes()).map_err(StageError::other)
    }

    fn decode(&self, bytes: &[u8]) -> Result<Checkpoint, String> {
        Checkpoint::from_bytes(bytes).map_err(|e| e.to_string())
    }

    fn state_iteration(state: &Checkpoint) -> u64 {
        state.iteration
    }

    fn restore(&mut self, ck: Checkpoint) -> Result<(), String> {
        self.trainer.restore(&ck).map_err(|e| e.to_string())
    }

    fn encode_log(&self, rows: &[LogRow]) -> Result<Vec<u8>, StageError> {
        log_to_parquet(log_table(rows))
    }

    fn decode_log(&self, bytes: &[u8]) -> Result<Vec<LogRow>, String> {
        log_rows(&log_from_parquet(bytes)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_log_survives_its_table() {
        let rows = vec![
            LogRow {
                iteration: 1,
                loss_g: 1.5,
                loss_lp: 0.25,
                loss_state: Some(0.1),
                loss_adv: Some(0.7),
                loss_d: Some(1.3),
                d_real: Some(0.6),
                d_fake: Some(0.4),
            },
            LogRow {
                iteration: 2,
                loss_g: 1.0,
                loss_lp: 0.2,
                loss_state: None,
                loss_adv: None,
                loss_d: None,
                d_real: None,
                d_fake: None,
            },
        ];
        assert_eq!(log_rows(&log_table(&rows).unwrap()).unwrap(), rows);
    }

    #[test]
    fn defaults_follow_the_model() {
        let single = TrainVideoGanParams::default();
        assert_eq!(single.config().lp, 0.05);
        assert_eq!(single.architecture().dna_k, 5);
        let multi = TrainVideoGanParams { model: ModelName::MultiDna, ..single.clone() };
        assert_eq!((multi.config().lp, multi.config().p, multi.config().lr_g), (1.0, 2, 2e-4));
        assert_eq!(multi.architecture().dna_k, 10);
        let l2 = TrainVideoGanParams { adv: Some(0.0), ..single };
        assert_eq!(l2.config().adv, 0.0);
        assert!(TrainVideoGan::validate(&TrainVideoGanParams { p: Some(3), ..l2.clone() }).is_err());
        let e = TrainVideoGan::validate(&TrainVideoGanParams { width: 0.0, ..l2.clone() });
        assert_eq!(e.unwrap_err().path, "width");
        let e = TrainVideoGan::validate(&TrainVideoGanParams { dna_k: Some(0), ..l2 });
        assert_eq!(e.unwrap_err().path, "dna_k");
    }
}
