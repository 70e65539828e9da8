//! The `predict_video` stage kind: a trained video GAN's predictions on a `frames` table
//! (`specs/video.md`, "Models" and "Evaluation"), as a `predictions` table that
//! `video_metrics` scores and `video_figures` draws.
//!
//! The single-frame model starts at frame `start` and predicts `steps` frames `frame_step`
//! raw frames apart recursively, feeding back its predicted frame and state; each probe
//! (`true`, `reversed`, `double`) gives it the recorded actions, their displacement from the
//! predicted state reversed, or doubled. The multi-frame models observe `start − frame_step`
//! and `start` and predict up to 4 frames at once, with the recorded actions only.
//!
//! The `states` output holds the single-frame model's predicted states (one row per
//! prediction; empty for the multi-frame models): `model`, `probe`, `seq_id`, `t`, `step`,
//! `x`, `y`, `z`, `pitch`, `yaw` — what the probes are measured with.

use std::sync::Arc;

use arrow::array::{ArrayRef, Float32Array, StringArray, UInt16Array, UInt32Array};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use engine::{
    Artifact, ArtifactType, Context, Form, Outputs, ParamError, Port, StageError, StageKind,
};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use video::model::trainer::{
    predict, Checkpoint, PredictConfig, Predicted, Probe, TrainConfig, VideoTrainer,
};
use video::model::ModelKind;

use super::frames::FRAMES;
use super::predictions::{self, Prediction, PREDICTIONS};
use super::sequences;
use crate::artifacts::CHECKPOINT;
use crate::training::DeviceKind;

/// The predicted states of `predict_video`.
pub const PREDICTED_STATES: ArtifactType =
    ArtifactType { name: "predicted_states", form: Form::Table, version: 1 };

/// The `predict_video` kind.
pub struct PredictVideo;

/// The actions a prediction is given, as pipelines name them (YAML's bare `true` is read as
/// the probe `true`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ProbeName {
    /// The recorded actions.
    True,
    /// The displacement each action commands, reversed (−1×).
    Reversed,
    /// The displacement each action commands, doubled (2×).
    Double,
}

impl<'de> Deserialize<'de> for ProbeName {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Bool(bool),
            Text(String),
        }
        const NAMES: &[&str] = &["true", "reversed", "double"];
        match Raw::deserialize(d)? {
            Raw::Bool(true) => Ok(ProbeName::True),
            Raw::Bool(false) => Err(D::Error::custom(
                "`false` is not a probe; the probes are true, reversed and double",
            )),
            Raw::Text(s) => match s.as_str() {
                "true" => Ok(ProbeName::True),
                "reversed" => Ok(ProbeName::Reversed),
                "double" => Ok(ProbeName::Double),
                other => Err(D::Error::unknown_variant(other, NAMES)),
            },
        }
    }
}

impl ProbeName {
    fn probe(self) -> Probe {
        match self {
            ProbeName::True => Probe::True,
            ProbeName::Reversed => Probe::Reversed,
            ProbeName::Double => Probe::Double,
        }
    }
}

/// The `with:` block of `predict_video`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct PredictVideoParams {
    /// The last observed raw frame.
    pub start: usize,
    /// Predictions per sequence (default: 6 single-frame, 4 multi-frame, at most 4 for them).
    pub steps: Option<usize>,
    /// Raw frames between predictions (default: the training clips').
    pub frame_step: Option<usize>,
    /// Probes of the single-frame model (default: true, reversed, double; multi-frame: true).
    pub probes: Option<Vec<ProbeName>>,
    /// The `model` column of the predictions (default: the model's kind, e.g. `single_dna`);
    /// name variants apart, e.g. `single_dna_l2`.
    pub name: Option<String>,
    /// Sequences per forward pass.
    pub batch: usize,
    /// `cpu` or `cuda`.
    pub device: DeviceKind,
}

impl Default for PredictVideoParams {
    fn default() -> Self {
        Self {
            start: 6,
            steps: None,
            frame_step: None,
            probes: None,
            name: None,
            batch: 16,
            device: DeviceKind::Cpu,
        }
    }
}

impl StageKind for PredictVideo {
    type Params = PredictVideoParams;
    const KIND: &'static str = "predict_video";
    const VERSION: u32 = 1;
    const DOC: &'static str = "a video GAN's predictions on test videos (recursive single-frame rollouts with action probes, multi-frame clips)";
    const INPUTS: &'static [Port] = &[
        Port::new("checkpoint", CHECKPOINT, "a trained model (train_video_gan)"),
        Port::new("frames", FRAMES, "the test videos (push_sim)"),
    ];
    const OUTPUTS: &'static [Port] = &[
        Port::new("predictions", PREDICTIONS, "model, probe, seq_id, context_t, t, step, image"),
        Port::new("states", PREDICTED_STATES, "the single-frame model's predicted states"),
    ];

    fn needs(p: &Self::Params) -> engine::Needs {
        p.device.needs()
    }

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        if p.steps == Some(0) {
            return Err(ParamError::new("steps", "must be positive"));
        }
        if p.frame_step == Some(0) {
            return Err(ParamError::new("frame_step", "must be positive"));
        }
        if p.batch == 0 {
            return Err(ParamError::new("batch", "must be positive"));
        }
        if p.probes.as_ref().is_some_and(Vec::is_empty) {
            return Err(ParamError::new("probes", "needs at least one probe"));
        }
        if p.name.as_ref().is_some_and(|n| n.is_empty() || n == "identity") {
            return Err(ParamError::new(
                "name",
                "must be non-empty and not `identity` (the baseline's name)",
            ));
        }
        p.device.validate("device")
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let ck = Checkpoint::from_bytes(ctx.file("checkpoint")?)
            .map_err(|e| StageError::bad_input("checkpoint", e.to_string()))?;
        let data = sequences(ctx, "frames")?;
        if data.resolution != ck.architecture.resolution {
            return Err(StageError::bad_input(
                "frames",
                format!(
                    "the frames are {0}×{0} but the model is {1}×{1}",
                    data.resolution, ck.architecture.resolution
                ),
            ));
        }
        let kind = ck.architecture.model;
        let single = kind == ModelKind::SingleDna;
        let steps = p.steps.unwrap_or(if single { 6 } else { kind.predicted() });
        let probes: Vec<Probe> = match &p.probes {
            Some(list) => list.iter().map(|x| x.probe()).collect(),
            None if single => vec![Probe::True, Probe::Reversed, Probe::Double],
            None => vec![Probe::True],
        };
        let device = p.device.device()?;
        // The optimizer state comes along with the weights and is not used.
        let mut trainer =
            VideoTrainer::from_checkpoint(&ck, ctx.seed(), TrainConfig::spec(kind), device.clone())
                .map_err(|e| StageError::bad_input("checkpoint", e.to_string()))?;
        let config = PredictConfig {
            start: p.start,
            steps,
            frame_step: p.frame_step.unwrap_or(ck.frame_step),
            batch: p.batch,
        };
        let name = p.name.clone().unwrap_or_else(|| kind.name().to_string());
        let mut rows: Vec<Predicted> = Vec::new();
        for probe in probes {
            ctx.progress().message(&format!("predicting with the {} actions", probe.name()));
            let out = predict(trainer.model.as_mut(), &data, &config, probe, &device)
                .map_err(|e| StageError::bad_input("frames", e.to_string()))?;
            rows.extend(out);
        }
        let table: Vec<Prediction> = rows
            .iter()
            .map(|r| Prediction {
                model: name.clone(),
                probe: r.probe.name().to_string(),
                seq_id: r.seq_id,
                context_t: r.context_t as u16,
                t: r.t as u16,
                step: r.step as u16,
                image: r.image.clone(),
            })
            .collect();
        Ok(Outputs::from([
            (
                "predictions".to_string(),
                Artifact::Table(predictions::to_table(data.resolution, &table)),
            ),
            ("states".to_string(), Artifact::Table(states_table(&name, &rows))),
        ]))
    }
}

/// The `states` output of `rows` (those with a predicted state).
fn states_table(name: &str, rows: &[Predicted]) -> RecordBatch {
    let rows: Vec<(&Predicted, [f32; 5])> =
        rows.iter().filter_map(|r| r.state.map(|s| (r, s))).collect();
    let mut fields = vec![
        Field::new("model", DataType::Utf8, false),
        Field::new("probe", DataType::Utf8, false),
        Field::new("seq_id", DataType::UInt32, false),
        Field::new("t", DataType::UInt16, false),
        Field::new("step", DataType::UInt16, false),
    ];
    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(rows.iter().map(|_| name))),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|(r, _)| r.probe.name()))),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|(r, _)| r.seq_id))),
        Arc::new(UInt16Array::from_iter_values(rows.iter().map(|(r, _)| r.t as u16))),
        Arc::new(UInt16Array::from_iter_values(rows.iter().map(|(r, _)| r.step as u16))),
    ];
    for (i, c) in ["x", "y", "z", "pitch", "yaw"].into_iter().enumerate() {
        fields.push(Field::new(c, DataType::Float32, false));
        columns.push(Arc::new(Float32Array::from_iter_values(rows.iter().map(|(_, s)| s[i]))));
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), columns)
        .expect("consistent columns: this is a bug in pipeline")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn probes_read_including_a_bare_true() {
        let p: PredictVideoParams =
            serde_json::from_str(r#"{"probes": [true, "reversed", "true", "double"]}"#).unwrap();
        assert_eq!(
            p.probes.unwrap(),
            [ProbeName::True, ProbeName::Reversed, ProbeName::True, ProbeName::Double]
        );
        let e = serde_json::from_str::<PredictVideoParams>(r#"{"probes": ["revresed"]}"#);
        assert!(e.unwrap_err().to_string().contains("unknown variant `revresed`"));
        assert!(serde_json::from_str::<PredictVideoParams>(r#"{"probes": [false]}"#).is_err());
    }
}
