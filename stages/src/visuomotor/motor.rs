//! The `encode` and `train_motor` stage kinds (`specs/visuomotor.md`, "Names"): the VAE-GAN's
//! encoder turns every demonstration frame into its latent (the posterior mean μ, in
//! evaluation mode), and the motor network learns the next frame's joints from the latents with
//! the task, object and colour one-hots.
//!
//! The `latents` table: `demo_id` (uint32), `t` (uint16), `z` (fixed_size_list<float32, L>), in
//! the demos table's row order; schema metadata `latent` (L).

use std::sync::Arc;

use arrow::array::{
    ArrayRef, AsArray, FixedSizeListArray, Float32Array, Float64Array, UInt16Array, UInt32Array,
    UInt64Array,
};
use arrow::datatypes::{
    DataType, Field, Float32Type, Float64Type, Schema, UInt16Type, UInt32Type, UInt64Type,
};
use arrow::record_batch::RecordBatch;
use engine::{
    Artifact, ArtifactType, Context, Form, Outputs, ParamError, Port, StageError, StageKind,
};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use train::driver::Training;
use visuomotor::model::motor::MotorConfig;
use visuomotor::model::motor_train::{MotorTrainer, Sequence, FORMAT};
use visuomotor::model::net::Cell;
use visuomotor::model::vaegan::data::FrameSet;
use visuomotor::model::vaegan::layers::Pass;
use visuomotor::model::vaegan::VaeGan;
use visuomotor::policy::{motor_input, motor_input_len};
use visuomotor::sim::objects::{Color, ObjectKind};
use visuomotor::sim::task::TaskKind;

use super::demos::{DemosView, DEMOS};
use super::train_vaegan::{to_frame_set, AttentionName};
use crate::artifacts::{CHECKPOINT, LOG};
use crate::training::{
    checkpoint_iteration, checkpoint_state, log_from_parquet, log_to_parquet, DeviceKind,
    EngineHost,
};

pub const LATENTS: ArtifactType = ArtifactType { name: "latents", form: Form::Table, version: 1 };

/// The `encode` kind.
pub struct Encode;

/// The `with:` block of `encode`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct EncodeParams {
    /// `cpu` or `cuda`.
    pub device: DeviceKind,
}

/// Frames encoded per forward pass.
const CHUNK: usize = 64;

impl StageKind for Encode {
    type Params = EncodeParams;
    const KIND: &'static str = "encode";
    const VERSION: u32 = 1;
    const DOC: &'static str =
        "encodes every demonstration frame into the VAE-GAN's latent (the posterior mean)";
    const INPUTS: &'static [Port] = &[
        Port::new("checkpoint", CHECKPOINT, "a train_vaegan checkpoint"),
        Port::new("demos", DEMOS, "the demonstrations to encode"),
    ];
    const OUTPUTS: &'static [Port] = &[Port::new("latents", LATENTS, "one latent per frame")];

    fn needs(p: &Self::Params) -> engine::Needs {
        p.device.needs()
    }

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        p.device.validate("device")
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let device = p.device.device()?;
        let mut model = VaeGan::from_bytes(ctx.file("checkpoint")?, &device)
            .map_err(|e| StageError::bad_input("checkpoint", e.to_string()))?;
        let view = DemosView::new(ctx.table("demos")?)
            .map_err(|e| StageError::bad_input("demos", e.to_string()))?;
        let frames = to_frame_set(&view, AttentionName::None)
            .map_err(|e| StageError::bad_input("demos", e))?;
        if frames.resolution != model.config.resolution {
            return Err(StageError::bad_input(
                "demos",
                format!(
                    "frames of {0}×{0} for an encoder of {1}×{1}",
                    frames.resolution, model.config.resolution
                ),
            ));
        }
        let z = encode_all(&mut model, &frames).map_err(StageError::other)?;
        let ids: Vec<u32> = (0..view.len()).map(|r| view.demo_id(r)).collect();
        let ts: Vec<u16> = (0..view.len()).map(|r| view.t(r)).collect();
        let table = latents_table(&ids, &ts, &z, model.config.latent).map_err(StageError::other)?;
        Ok(Outputs::from([("latents".to_string(), Artifact::Table(table))]))
    }
}

/// μ of every frame, in row order, `latent` values each.
pub fn encode_all(model: &mut VaeGan, frames: &FrameSet) -> candle_core::Result<Vec<f32>> {
    let device = model.opt_eg.vars[0].1.device().clone();
    let (o, c) = (model.config.objects, model.config.colours);
    let mut out = Vec::with_capacity(frames.len() * model.config.latent);
    let rows: Vec<usize> = (0..frames.len()).collect();
    for chunk in rows.chunks(CHUNK) {
        let b = frames.batch(chunk, o, c, &device)?;
        let (mu, _) = model.encoder.forward(&b.frames, &b.one_hots, Pass::EVAL)?;
        out.extend(mu.flatten_all()?.to_vec1::<f32>()?);
    }
    Ok(out)
}

/// The latents table (see the module docs).
pub fn latents_table(
    ids: &[u32],
    ts: &[u16],
    z: &[f32],
    latent: usize,
) -> Result<RecordBatch, arrow::error::ArrowError> {
    let item = Arc::new(Field::new_list_field(DataType::Float32, false));
    let zs = FixedSizeListArray::try_new(
        item.clone(),
        latent as i32,
        Arc::new(Float32Array::from(z.to_vec())),
        None,
    )?;
    let schema = Schema::new(vec![
        Field::new("demo_id", DataType::UInt32, false),
        Field::new("t", DataType::UInt16, false),
        Field::new("z", DataType::FixedSizeList(item, latent as i32), false),
    ])
    .with_metadata(std::collections::HashMap::from([("latent".to_string(), latent.to_string())]));
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(ids.to_vec())),
        Arc::new(UInt16Array::from(ts.to_vec())),
        Arc::new(zs),
    ];
    RecordBatch::try_new(Arc::new(schema), columns)
}

/// The `train_motor` kind.
pub struct TrainMotor;

/// The motor network's cell.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum CellName {
    /// Stacked layer-normalized LSTMs.
    #[default]
    Lstm,
    /// A bidirectional LSTM over a window of past latents with attention.
    BilstmAttention,
}

/// The `with:` block of `train_motor`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TrainMotorParams {
    /// `lstm` or `bilstm_attention`.
    pub cell: CellName,
    pub layers: usize,
    pub hidden: usize,
    /// Gaussians of the mixture density head.
    pub components: usize,
    /// Dropout probability between layers and before the head.
    pub dropout: f64,
    /// Frames per training window.
    pub window: usize,
    /// Past frames the `bilstm_attention` cell attends over.
    pub attention_window: usize,
    /// Whether the network also reads the arm's joints at each frame and predicts their
    /// change to the next frame (a robot's joint encoders). The spec's input is the latent
    /// and the command only (`false`); without the joints the network must read the arm's
    /// pose from the latent, and at this scale it does not (see the README).
    pub proprioception: bool,
    /// Adam's learning rate (β₁ 0.9).
    pub lr: f64,
    /// Training iterations (more iterations when resuming).
    pub iterations: u64,
    /// Windows per batch.
    pub batch_size: usize,
    /// `cpu` or `cuda`.
    pub device: DeviceKind,
}

impl Default for TrainMotorParams {
    fn default() -> Self {
        Self {
            cell: CellName::Lstm,
            layers: 3,
            hidden: 64,
            components: 32,
            dropout: 0.5,
            window: 20,
            attention_window: 8,
            proprioception: true,
            lr: 1e-3,
            iterations: 1000,
            batch_size: 16,
            device: DeviceKind::Cpu,
        }
    }
}

pub use visuomotor::policy::ONE_HOTS;

impl TrainMotorParams {
    pub fn cell(&self) -> Cell {
        match self.cell {
            CellName::Lstm => Cell::Lstm,
            CellName::BilstmAttention => Cell::BiLstmAttention { window: self.attention_window },
        }
    }

    pub fn config(&self, latent: usize) -> MotorConfig {
        MotorConfig {
            input: motor_input_len(latent, self.proprioception),
            layers: self.layers,
            hidden: self.hidden,
            components: self.components,
            joints: 7,
            dropout: self.dropout,
            sigma_floor: 0.01,
        }
    }
}

impl StageKind for TrainMotor {
    type Params = TrainMotorParams;
    const KIND: &'static str = "train_motor";
    const VERSION: u32 = 2;
    const DOC: &'static str = "trains the motor network (LSTM + mixture density head) on latents and the demonstrations' joints";
    const INPUTS: &'static [Port] = &[
        Port::new("latents", LATENTS, "the frames' latents (encode)"),
        Port::new("demos", DEMOS, "the demonstrations the latents encode"),
        Port::optional("resume", CHECKPOINT, "a checkpoint to continue from"),
    ];
    const OUTPUTS: &'static [Port] = &[
        Port::new("checkpoint", CHECKPOINT, "weights, Adam state, iteration"),
        Port::new("log", LOG, "one row per iteration: the negative log-likelihood"),
    ];

    fn needs(p: &Self::Params) -> engine::Needs {
        p.device.needs()
    }

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        for (path, v) in [
            ("layers", p.layers),
            ("hidden", p.hidden),
            ("components", p.components),
            ("window", p.window),
            ("attention_window", p.attention_window),
            ("batch_size", p.batch_size),
        ] {
            if v == 0 {
                return Err(ParamError::new(path, "must be positive"));
            }
        }
        if !(0.0..1.0).contains(&p.dropout) {
            return Err(ParamError::new("dropout", "must be in [0, 1)"));
        }
        if !(p.lr.is_finite() && p.lr > 0.0) {
            return Err(ParamError::new("lr", "must be a positive number"));
        }
        p.device.validate("device")
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let (data, latent) = sequences(ctx, p.proprioception)?;
        let config = p.config(latent);
        let device = p.device.device()?;
        let mut trainer = match ctx.optional_file("resume") {
            Some(bytes) => {
                let t = MotorTrainer::from_bytes(bytes, &device)
                    .map_err(|e| StageError::bad_input("resume", e.to_string()))?;
                if t.motor.config() != config
                    || t.motor.cell() != p.cell()
                    || t.window != p.window
                    || t.proprioception != p.proprioception
                {
                    return Err(StageError::bad_input(
                        "resume",
                        "the checkpoint's network differs from the requested one",
                    ));
                }
                t
            }
            None => MotorTrainer::new(config, p.cell(), p.window, p.lr, ctx.seed(), &device)
                .map_err(StageError::other)?
                .with_proprioception(p.proprioception),
        };
        let mut run = Run { trainer: &mut trainer, data: &data, batch_size: p.batch_size };
        let rows = train::driver::drive(&mut run, p.iterations, &EngineHost(ctx))?;
        let bytes = trainer.to_bytes().map_err(StageError::other)?;
        Ok(Outputs::from([
            ("checkpoint".to_string(), Artifact::File(bytes)),
            ("log".to_string(), Artifact::Table(log_table(&rows).map_err(StageError::other)?)),
        ]))
    }
}

/// The training sequences of the `latents` and `demos` inputs (rows in the same order) and the
/// latent's size.
fn sequences(ctx: &Context, proprioception: bool) -> Result<(Vec<Sequence>, usize), StageError> {
    let lat = ctx.table("latents")?;
    let view = DemosView::new(ctx.table("demos")?)
        .map_err(|e| StageError::bad_input("demos", e.to_string()))?;
    to_sequences(lat, &view, proprioception).map_err(|e| StageError::bad_input("latents", e))
}

/// [`sequences`] of read tables.
pub fn to_sequences(
    lat: &RecordBatch,
    view: &DemosView,
    proprioception: bool,
) -> Result<(Vec<Sequence>, usize), String> {
    let col =
        |name: &str| lat.column_by_name(name).ok_or_else(|| format!("missing column `{name}`"));
    let ids = col("demo_id")?.as_primitive_opt::<UInt32Type>().ok_or("`demo_id` is not uint32")?;
    let ts = col("t")?.as_primitive_opt::<UInt16Type>().ok_or("`t` is not uint16")?;
    let z = col("z")?.as_fixed_size_list_opt().ok_or("`z` is not a fixed-size list")?;
    let latent = z.value_length() as usize;
    let values = z.values().as_primitive_opt::<Float32Type>().ok_or("`z` does not hold float32")?;
    if lat.num_rows() != view.len() {
        return Err(format!("{} latents for {} demonstration frames", lat.num_rows(), view.len()));
    }
    let mut out: Vec<Sequence> = Vec::new();
    let mut current: Option<u32> = None;
    let mut joints: Vec<[f32; 7]> = Vec::new();
    let flush =
        |inputs: &mut Vec<Vec<f32>>, joints: &mut Vec<[f32; 7]>, out: &mut Vec<Sequence>| {
            if inputs.len() >= 2 {
                let targets = joints
                    .windows(2)
                    .map(|w| {
                        if proprioception {
                            std::array::from_fn(|k| w[1][k] - w[0][k])
                        } else {
                            w[1]
                        }
                    })
                    .collect();
                out.push(Sequence { inputs: inputs[..inputs.len() - 1].to_vec(), targets });
            }
            inputs.clear();
            joints.clear();
        };
    let mut inputs: Vec<Vec<f32>> = Vec::new();
    for row in 0..view.len() {
        if ids.value(row) != view.demo_id(row) || ts.value(row) != view.t(row) {
            return Err(format!(
                "row {row}: latent of (demo {}, t {}) beside frame (demo {}, t {})",
                ids.value(row),
                ts.value(row),
                view.demo_id(row),
                view.t(row)
            ));
        }
        if current != Some(view.demo_id(row)) {
            flush(&mut inputs, &mut joints, &mut out);
            current = Some(view.demo_id(row));
        }
        let z = &values.values()[row * latent..(row + 1) * latent];
        let task = TaskKind::from_name(view.task(row))
            .ok_or_else(|| format!("row {row}: unknown task `{}`", view.task(row)))?;
        let object = ObjectKind::from_name(view.object(row))
            .ok_or_else(|| format!("row {row}: unknown object"))?;
        let colour = Color::from_name(view.colour(row))
            .ok_or_else(|| format!("row {row}: unknown colour"))?;
        let hot = visuomotor::policy::one_hots_of(task, object, colour);
        let now = view.joints(row);
        inputs.push(motor_input(z, proprioception.then_some(&now), &hot));
        joints.push(now);
    }
    flush(&mut inputs, &mut joints, &mut out);
    if out.is_empty() {
        return Err("no demonstration has two frames".into());
    }
    Ok((out, latent))
}

/// The motor log: `iteration` (uint64) and `nll` (float64).
pub fn log_table(rows: &[(u64, f32)]) -> Result<RecordBatch, arrow::error::ArrowError> {
    let schema = Schema::new(vec![
        Field::new("iteration", DataType::UInt64, false),
        Field::new("nll", DataType::Float64, false),
    ]);
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.0))),
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.1 as f64))),
    ];
    RecordBatch::try_new(Arc::new(schema), columns)
}

struct Run<'a> {
    trainer: &'a mut MotorTrainer,
    data: &'a [Sequence],
    batch_size: usize,
}

impl Training<StageError> for Run<'_> {
    type Row = (u64, f32);
    type State = Vec<u8>;

    fn iteration(&self) -> u64 {
        self.trainer.step
    }

    fn step(&mut self) -> Result<(u64, f32), StageError> {
        let nll = self.trainer.train_step(self.data, self.batch_size).map_err(StageError::other)?;
        Ok((self.trainer.step, nll))
    }

    fn describe(&self, r: &(u64, f32)) -> String {
        format!("it {} nll {:.4}", r.0, r.1)
    }

    fn save(&self) -> Result<Vec<u8>, StageError> {
        self.trainer.to_bytes().map_err(StageError::other)
    }

    fn decode(&self, bytes: &[u8]) -> Result<Vec<u8>, String> {
        checkpoint_state(bytes, FORMAT)
    }

    fn state_iteration(state: &Vec<u8>) -> u64 {
        checkpoint_iteration(state, FORMAT)
    }

    fn restore(&mut self, state: Vec<u8>) -> Result<(), String> {
        let device = self.trainer.motor.device();
        let t = MotorTrainer::from_bytes(&state, &device).map_err(|e| e.to_string())?;
        if t.motor.config() != self.trainer.motor.config()
            || t.motor.cell() != self.trainer.motor.cell()
            || t.proprioception != self.trainer.proprioception
        {
            return Err("the saved state is of another network".into());
        }
        *self.trainer = t;
        Ok(())
    }

    fn encode_log(&self, rows: &[(u64, f32)]) -> Result<Vec<u8>, StageError> {
        log_to_parquet(log_table(rows))
    }

    fn decode_log(&self, bytes: &[u8]) -> Result<Vec<(u64, f32)>, String> {
        let t = log_from_parquet(bytes)?;
        if t.schema().fields() != log_table(&[]).map_err(|e| e.to_string())?.schema().fields() {
            return Err("its log has other columns".into());
        }
        let it = t.column(0).as_primitive::<UInt64Type>();
        let nll = t.column(1).as_primitive::<Float64Type>();
        Ok((0..t.num_rows()).map(|i| (it.value(i), nll.value(i) as f32)).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    use crate::visuomotor::testing::{pipeline, run};

    fn table(a: &Artifact) -> &RecordBatch {
        match a {
            Artifact::Table(t) => t,
            other => panic!("not a table: {other:?}"),
        }
    }

    fn small(iterations: u64) -> serde_json::Value {
        json!({"layers": 2, "hidden": 8, "components": 2, "window": 6, "iterations": iterations, "batch_size": 2, "lr": 0.01})
    }

    #[test]
    fn encode_gives_one_latent_per_frame_in_row_order() {
        let (demos, vaegan, latents) = pipeline();
        let (d, l) = (table(&demos), table(&latents));
        assert_eq!(l.num_rows(), d.num_rows());
        assert_eq!(l.schema().metadata()["latent"], "6");
        let view = DemosView::new(d).unwrap();
        let ids = l.column(0).as_primitive::<UInt32Type>();
        assert!((0..view.len()).all(|r| ids.value(r) == view.demo_id(r)));
        // The latent is the encoder's mean in evaluation mode: the same for the same frame.
        let again =
            run("encode", json!({}), vec![("checkpoint", vaegan), ("demos", demos)]).unwrap();
        assert_eq!(table(&again["latents"]), l);
        let z = l
            .column(2)
            .as_fixed_size_list()
            .values()
            .as_primitive::<Float32Type>()
            .values()
            .to_vec();
        assert!(z.iter().all(|v| v.is_finite()) && z.iter().any(|&v| v != z[0]));
    }

    #[test]
    fn train_motor_learns_from_latents_and_resumes_to_the_same_bytes() {
        let (demos, _, latents) = pipeline();
        let inputs = |extra: Option<Artifact>| {
            let mut v = vec![("latents", latents.clone()), ("demos", demos.clone())];
            if let Some(r) = extra {
                v.push(("resume", r));
            }
            v
        };
        let whole = run("train_motor", small(4), inputs(None)).unwrap();
        let log = table(&whole["log"]);
        assert_eq!(log.num_rows(), 4);
        let half = run("train_motor", small(2), inputs(None)).unwrap();
        let resumed =
            run("train_motor", small(2), inputs(Some(half["checkpoint"].clone()))).unwrap();
        let bytes = |a: &Artifact| match a {
            Artifact::File(b) => b.clone(),
            other => panic!("{other:?}"),
        };
        assert_eq!(bytes(&resumed["checkpoint"]), bytes(&whole["checkpoint"]));
        let t = MotorTrainer::from_bytes(&bytes(&whole["checkpoint"]), &candle_core::Device::Cpu)
            .unwrap();
        assert_eq!((t.step, t.motor.config().input, t.proprioception), (4, 6 + 7 + ONE_HOTS, true));
        // Without proprioception the network reads the latent and the command only.
        let mut spec = small(1);
        spec["proprioception"] = json!(false);
        let out = run("train_motor", spec, inputs(None)).unwrap();
        let t = MotorTrainer::from_bytes(&bytes(&out["checkpoint"]), &candle_core::Device::Cpu)
            .unwrap();
        assert_eq!((t.motor.config().input, t.proprioception), (6 + ONE_HOTS, false));
        // A checkpoint of the other kind of input is not resumed.
        let e = run("train_motor", small(2), inputs(Some(out["checkpoint"].clone()))).unwrap_err();
        assert!(e.to_string().contains("differs"), "{e}");
    }

    #[test]
    fn sequences_pair_each_frame_with_the_next_joints_and_mismatches_are_refused() {
        let (demos, _, latents) = pipeline();
        let view = DemosView::new(table(&demos)).unwrap();
        let (seqs, latent) = to_sequences(table(&latents), &view, false).unwrap();
        assert_eq!((seqs.len(), latent), (2, 6));
        let frames = (0..view.len()).filter(|&r| view.demo_id(r) == view.demo_id(0)).count();
        assert_eq!(seqs[0].targets.len(), frames - 1);
        assert_eq!(seqs[0].targets[0], view.joints(1));
        // The one-hots: task pick (first), object box, colour blue.
        let x = &seqs[0].inputs[0];
        assert_eq!(x.len(), 6 + ONE_HOTS);
        assert_eq!(x[6..].iter().sum::<f32>(), 3.0);
        // With proprioception: the frame's joints after the latent, and their change as target.
        let (own, _) = to_sequences(table(&latents), &view, true).unwrap();
        let (j0, j1) = (view.joints(0), view.joints(1));
        assert_eq!(own[0].inputs[0][..6], x[..6]);
        assert_eq!(own[0].inputs[0][6..13], j0);
        assert_eq!(own[0].inputs[0][13..], x[6..]);
        assert_eq!(own[0].targets[0], std::array::from_fn::<f32, 7, _>(|k| j1[k] - j0[k]));
        assert!(own[0].targets[0].iter().any(|&d| d != 0.0));
        // Latents of a reordered table are refused with the row.
        let l = table(&latents);
        let idx = arrow::array::UInt32Array::from_iter_values((0..l.num_rows() as u32).rev());
        let reversed = arrow::compute::take_record_batch(l, &idx).unwrap();
        let e = to_sequences(&reversed, &view, true).unwrap_err();
        assert!(e.starts_with("row 0:"), "{e}");
        let e = TrainMotor::validate(&TrainMotorParams {
            cell: CellName::BilstmAttention,
            attention_window: 0,
            ..Default::default()
        });
        assert_eq!(e.unwrap_err().path, "attention_window");
        let e = TrainMotor::validate(&TrainMotorParams { dropout: 1.0, ..Default::default() });
        assert_eq!(e.unwrap_err().path, "dropout");
    }
}
