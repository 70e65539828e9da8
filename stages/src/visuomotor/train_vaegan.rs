//! The `train_vaegan` stage kind: trains the VAE-GAN of `visuomotor::model::vaegan`
//! (`specs/visuomotor.md`, "Models") on the frames of a `demos` table, from scratch or resumed
//! from a checkpoint. `attention: teacher` trains the masked channels on the task-focused frames
//! (the target's attention pooled 7×7 to 4×4, thresholded at 128, upsampled, multiplied in);
//! `attention: none` is the baseline without the mask (the masked channels learn the frame).
//!
//! The log table (artifact `log`) has one row per iteration: `iteration` (uint64) and the
//! losses `loss_d`, `kl`, `reconstruction`, `cycle`, `adv`, `feature_matching` (float64).

use std::sync::Arc;

use arrow::array::{ArrayRef, AsArray, Float64Array, UInt64Array};
use arrow::datatypes::{DataType, Field, Float64Type, Schema, UInt64Type};
use arrow::record_batch::RecordBatch;
use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use train::driver::Training;
use visuomotor::model::vaegan::checkpoint::FORMAT;
use visuomotor::model::vaegan::data::FrameSet;
use visuomotor::model::vaegan::{Gan, Losses, VaeGan, VaeGanConfig};
use visuomotor::sim::objects::{Color, ObjectKind};

use super::demos::{DemosView, DEMOS};
use crate::artifacts::{CHECKPOINT, LOG};
use crate::training::{
    checkpoint_iteration, checkpoint_state, log_from_parquet, log_to_parquet, DeviceKind,
    EngineHost,
};

/// The `train_vaegan` kind.
pub struct TrainVaeGan;

/// The GAN variants, as pipelines name them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum GanName {
    /// The auxiliary-classifier GAN of the original.
    Acgan,
    /// Spectral norm in D, hinge loss.
    Sngan,
    /// Spectral norm in G and D, self-attention, hinge loss, TTUR (the seed's best).
    #[default]
    Sagan,
    /// Wasserstein critic with a gradient penalty at interpolates (first-order estimate).
    WganGp,
    /// The AC-GAN loss with a gradient penalty around real frames (first-order estimate).
    Dragan,
    /// The Cramér distance critic with a gradient penalty (first-order estimate).
    Cramer,
    /// The Fisher IPM with its second-moment constraint (augmented Lagrangian).
    Fisher,
}

impl GanName {
    pub fn gan(self) -> Gan {
        match self {
            GanName::Acgan => Gan::Acgan,
            GanName::Sngan => Gan::Sngan,
            GanName::Sagan => Gan::Sagan,
            GanName::WganGp => Gan::WganGp,
            GanName::Dragan => Gan::Dragan,
            GanName::Cramer => Gan::Cramer,
            GanName::Fisher => Gan::Fisher,
        }
    }
}

/// Where the masked channels' targets come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum AttentionName {
    /// The task-focused frame of the teacher's attention.
    #[default]
    Teacher,
    /// No mask: the baseline.
    None,
}

/// The `with:` block of `train_vaegan`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TrainVaeGanParams {
    /// `acgan`, `sngan`, `sagan`, `wgan_gp`, `dragan`, `cramer` or `fisher`.
    pub gan: GanName,
    /// `teacher` or `none`.
    pub attention: AttentionName,
    /// Channel multiplier d (16d … 128d channels).
    pub width: f64,
    /// Size of the latent z.
    pub latent: usize,
    /// Training iterations (more iterations when resuming).
    pub iterations: u64,
    /// Frames per batch.
    pub batch_size: usize,
    /// `cpu` or `cuda`.
    pub device: DeviceKind,
}

impl Default for TrainVaeGanParams {
    fn default() -> Self {
        Self {
            gan: GanName::Sagan,
            attention: AttentionName::Teacher,
            width: 1.0,
            latent: 64,
            iterations: 1000,
            batch_size: 16,
            device: DeviceKind::Cpu,
        }
    }
}

impl TrainVaeGanParams {
    /// The model's configuration for frames of `resolution`.
    pub fn config(&self, resolution: usize) -> VaeGanConfig {
        VaeGanConfig {
            resolution,
            latent: self.latent,
            ..VaeGanConfig::spec(self.gan.gan(), self.width)
        }
    }
}

/// The threshold of the teacher's attention (a cell covered at least half).
pub const ATTENTION_THRESHOLD: u8 = 128;

impl StageKind for TrainVaeGan {
    type Params = TrainVaeGanParams;
    const KIND: &'static str = "train_vaegan";
    const VERSION: u32 = 1;
    const DOC: &'static str = "trains the visuomotor VAE-GAN (a GAN variant, with or without the teacher's attention) on demonstration frames";
    const INPUTS: &'static [Port] = &[
        Port::new("demos", DEMOS, "the demonstrations (pick_sim)"),
        Port::optional("resume", CHECKPOINT, "a checkpoint to continue from"),
    ];
    const OUTPUTS: &'static [Port] = &[
        Port::new("checkpoint", CHECKPOINT, "weights, buffers, Adam state, iteration"),
        Port::new("log", LOG, "one row per iteration: the losses"),
    ];

    fn needs(p: &Self::Params) -> engine::Needs {
        p.device.needs()
    }

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        if p.batch_size == 0 {
            return Err(ParamError::new("batch_size", "must be positive"));
        }
        if p.latent == 0 {
            return Err(ParamError::new("latent", "must be positive"));
        }
        // Sizes are checked at the spec's resolution here and at the data's in `run`.
        if let Err(e) = p.config(64).check() {
            return Err(ParamError::new("width", e));
        }
        p.device.validate("device")
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let data = frame_set(ctx, "demos", p.attention)?;
        let config = p.config(data.resolution);
        config.check().map_err(|e| StageError::bad_input("demos", e))?;
        let device = p.device.device()?;
        let mut model = match ctx.optional_file("resume") {
            Some(bytes) => {
                let m = VaeGan::from_bytes(bytes, &device)
                    .map_err(|e| StageError::bad_input("resume", e.to_string()))?;
                if m.config != config {
                    return Err(StageError::bad_input(
                        "resume",
                        format!(
                            "the checkpoint's configuration {} differs from the requested {}",
                            m.config.to_json(),
                            config.to_json()
                        ),
                    ));
                }
                m
            }
            None => VaeGan::new(config, ctx.seed(), &device).map_err(StageError::other)?,
        };
        let mut run = Run { model: &mut model, data: &data, batch_size: p.batch_size };
        let rows = train::driver::drive(&mut run, p.iterations, &EngineHost(ctx))?;
        let bytes = model.to_bytes().map_err(StageError::other)?;
        Ok(Outputs::from([
            ("checkpoint".to_string(), Artifact::File(bytes)),
            ("log".to_string(), Artifact::Table(log_table(&rows).map_err(StageError::other)?)),
        ]))
    }
}

/// The frames of the demos table at `port`, their masked targets and classes.
pub fn frame_set(
    ctx: &Context,
    port: &str,
    attention: AttentionName,
) -> Result<FrameSet, StageError> {
    let view =
        DemosView::new(ctx.table(port)?).map_err(|e| StageError::bad_input(port, e.to_string()))?;
    to_frame_set(&view, attention).map_err(|e| StageError::bad_input(port, e))
}

/// [`frame_set`] of a read table.
pub fn to_frame_set(view: &DemosView, attention: AttentionName) -> Result<FrameSet, String> {
    if view.is_empty() {
        return Err("the table has no frames".into());
    }
    let mut set = FrameSet { resolution: view.resolution, ..Default::default() };
    for row in 0..view.len() {
        let object = ObjectKind::from_name(view.object(row))
            .ok_or_else(|| format!("row {row}: unknown object `{}`", view.object(row)))?;
        let colour = Color::from_name(view.colour(row))
            .ok_or_else(|| format!("row {row}: unknown colour `{}`", view.colour(row)))?;
        set.images.extend_from_slice(view.image(row));
        match attention {
            AttentionName::Teacher => {
                set.masked.extend(view.masked_image(row, ATTENTION_THRESHOLD))
            }
            AttentionName::None => set.masked.extend_from_slice(view.image(row)),
        }
        set.objects.push(ObjectKind::ALL.iter().position(|&k| k == object).expect("listed") as u32);
        set.colours.push(Color::ALL.iter().position(|&c| c == colour).expect("listed") as u32);
    }
    Ok(set)
}

const COLUMNS: [&str; 6] = ["loss_d", "kl", "reconstruction", "cycle", "adv", "feature_matching"];

/// One log row: the iteration done and its losses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LogRow {
    pub iteration: u64,
    pub losses: Losses,
}

fn values(l: &Losses) -> [f32; 6] {
    [l.d, l.kl, l.reconstruction, l.cycle, l.adv, l.feature_matching]
}

/// The log table of `rows` (see the module documentation).
pub fn log_table(rows: &[LogRow]) -> Result<RecordBatch, arrow::error::ArrowError> {
    let mut fields = vec![Field::new("iteration", DataType::UInt64, false)];
    let mut arrays: Vec<ArrayRef> =
        vec![Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.iteration)))];
    for (k, name) in COLUMNS.iter().enumerate() {
        fields.push(Field::new(*name, DataType::Float64, false));
        arrays.push(Arc::new(Float64Array::from_iter_values(
            rows.iter().map(|r| values(&r.losses)[k] as f64),
        )));
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), arrays)
}

/// The rows of a table of [`log_table`].
pub fn log_rows(t: &RecordBatch) -> Result<Vec<LogRow>, String> {
    let want = log_table(&[]).map_err(|e| e.to_string())?;
    if t.schema().fields() != want.schema().fields() {
        return Err("its log has other columns".into());
    }
    let col = |i: usize| t.column(i).as_primitive::<Float64Type>().values().to_vec();
    let cols: Vec<Vec<f64>> = (1..=6).map(col).collect();
    let iteration = t.column(0).as_primitive::<UInt64Type>().values().to_vec();
    Ok((0..t.num_rows())
        .map(|i| LogRow {
            iteration: iteration[i],
            losses: Losses {
                d: cols[0][i] as f32,
                kl: cols[1][i] as f32,
                reconstruction: cols[2][i] as f32,
                cycle: cols[3][i] as f32,
                adv: cols[4][i] as f32,
                feature_matching: cols[5][i] as f32,
            },
        })
        .collect())
}

/// The model on its data as the resumable driver's model.
struct Run<'a> {
    model: &'a mut VaeGan,
    data: &'a FrameSet,
    batch_size: usize,
}

impl Training<StageError> for Run<'_> {
    type Row = LogRow;
    type State = Vec<u8>;

    fn iteration(&self) -> u64 {
        self.model.step
    }

    fn step(&mut self) -> Result<LogRow, StageError> {
        let losses = self.model.train_on(self.data, self.batch_size).map_err(StageError::other)?;
        Ok(LogRow { iteration: self.model.step, losses })
    }

    fn describe(&self, r: &LogRow) -> String {
        let l = r.losses;
        format!(
            "it {} loss_d {:.4} reconstruction {:.4} kl {:.4} adv {:.4}",
            r.iteration, l.d, l.reconstruction, l.kl, l.adv
        )
    }

    fn save(&self) -> Result<Vec<u8>, StageError> {
        self.model.to_bytes().map_err(StageError::other)
    }

    fn decode(&self, bytes: &[u8]) -> Result<Vec<u8>, String> {
        checkpoint_state(bytes, FORMAT)
    }

    fn state_iteration(state: &Vec<u8>) -> u64 {
        checkpoint_iteration(state, FORMAT)
    }

    fn restore(&mut self, state: Vec<u8>) -> Result<(), String> {
        self.model.restore(&state).map_err(|e| e.to_string())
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
    use serde_json::json;

    fn run(
        kind: &str,
        params: serde_json::Value,
        inputs: Vec<(&str, Artifact)>,
        seed: u64,
    ) -> Outputs {
        let registry = crate::registry();
        let stage = registry.get(kind).unwrap();
        let resolved = stage.resolve(&params).unwrap();
        let inputs = inputs.into_iter().map(|(k, v)| (k.to_string(), v));
        stage.run(&resolved, &Context::for_test(inputs, seed)).unwrap()
    }

    fn demos() -> Artifact {
        let params = json!({"tasks": ["pick"], "objects": ["bowl", "ball"], "colours": ["red"],
            "demos_per_pair": 1, "resolution": 32, "disturbed": 0.0});
        run("pick_sim", params, vec![], 3).remove("demos").unwrap()
    }

    fn train(extra: serde_json::Value, inputs: Vec<(&str, Artifact)>) -> Outputs {
        let mut params =
            json!({"gan": "acgan", "width": 0.25, "latent": 8, "iterations": 3, "batch_size": 4});
        params.as_object_mut().unwrap().extend(extra.as_object().unwrap().clone());
        run("train_vaegan", params, inputs, 5)
    }

    fn bytes(a: &Artifact) -> Vec<u8> {
        match a {
            Artifact::File(b) => b.clone(),
            other => panic!("not a file: {other:?}"),
        }
    }

    #[test]
    fn trains_logs_and_resumes_to_the_bytes_of_one_run() {
        let d = demos();
        let whole = train(json!({"iterations": 4}), vec![("demos", d.clone())]);
        let Artifact::Table(log) = &whole["log"] else { panic!("log is a table") };
        let rows = log_rows(log).unwrap();
        assert_eq!(rows.iter().map(|r| r.iteration).collect::<Vec<_>>(), [1, 2, 3, 4]);
        assert!(rows.iter().all(|r| r.losses.reconstruction.is_finite() && r.losses.d.is_finite()));
        let half = train(json!({"iterations": 2}), vec![("demos", d.clone())]);
        let resumed = train(
            json!({"iterations": 2}),
            vec![("demos", d.clone()), ("resume", half["checkpoint"].clone())],
        );
        assert_eq!(bytes(&resumed["checkpoint"]), bytes(&whole["checkpoint"]));
        let model =
            VaeGan::from_bytes(&bytes(&whole["checkpoint"]), &candle_core::Device::Cpu).unwrap();
        assert_eq!((model.step, model.config.resolution, model.config.latent), (4, 32, 8));
    }

    #[test]
    fn the_teacher_mask_blacks_out_what_the_target_does_not_cover() {
        let Artifact::Table(t) = demos() else { panic!() };
        let view = DemosView::new(&t).unwrap();
        let teacher = to_frame_set(&view, AttentionName::Teacher).unwrap();
        let none = to_frame_set(&view, AttentionName::None).unwrap();
        assert_eq!(none.masked, none.images);
        assert_eq!(teacher.images, none.images);
        let black = teacher.masked.iter().filter(|&&v| v == 0).count();
        assert!(black > teacher.masked.len() / 2, "{black} of {} black", teacher.masked.len());
        assert!(teacher.masked.iter().zip(&teacher.images).all(|(m, i)| *m == 0 || m == i));
        assert_eq!(teacher.objects.iter().collect::<std::collections::BTreeSet<_>>().len(), 2);
    }

    #[test]
    fn bad_parameters_and_inputs_are_refused() {
        let check = |p: TrainVaeGanParams| TrainVaeGan::validate(&p).map_err(|e| e.path);
        let d = TrainVaeGanParams::default();
        assert_eq!(
            check(TrainVaeGanParams { batch_size: 0, ..d.clone() }),
            Err("batch_size".into())
        );
        assert_eq!(check(TrainVaeGanParams { width: 0.1, ..d.clone() }), Err("width".into()));
        assert!(check(TrainVaeGanParams { gan: GanName::Acgan, width: 0.1, ..d }).is_ok());
        let registry = crate::registry();
        let stage = registry.get("train_vaegan").unwrap();
        assert!(stage.resolve(&json!({"gan": "biggan"})).is_err());
        // A checkpoint of another configuration.
        let dm = demos();
        let other = train(json!({"gan": "sngan"}), vec![("demos", dm.clone())]);
        let params = stage
            .resolve(&json!({"gan": "acgan", "width": 0.25, "latent": 8, "iterations": 1}))
            .unwrap();
        let ctx = Context::for_test(
            [("demos".to_string(), dm), ("resume".to_string(), other["checkpoint"].clone())],
            5,
        );
        let e = stage.run(&params, &ctx).unwrap_err().to_string();
        assert!(e.contains("resume") && e.contains("differs"), "{e}");
    }
}
