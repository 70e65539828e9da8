//! Training and prediction of the video GANs (`specs/video.md`, "Losses and optimization"),
//! whatever the model: a [`VideoTrainer`] holds a [`VideoGan`], both optimizers and the
//! iteration count; [`VideoTrainer::train_step`] is one iteration, [`predict`] the test-time
//! rollouts, [`Checkpoint`] the whole state as safetensors.
//!
//! One iteration on a batch of clips (context x, state-actions a, true future y):
//! 1. the generator predicts G(x, a) (and the next state ŝ where the model has a state head);
//! 2. unless λ_adv = 0 (the "L2" ablation, which has no discriminator to train), the
//!    discriminator steps on BCE(D(x, a, y), 0.9) + BCE(D(x, a, G(x, a)), 0) (one-sided label
//!    smoothing), then every discriminator variable except batch norms is clipped to ±`clip`;
//! 3. the generator steps on λ_adv · BCE(D(x, a, G(x, a)), 1) + λ_lp · mean |G(x, a) − y|ᵖ +
//!    λ_state · mean (ŝ − s)² (means over every element, so the weights do not depend on the
//!    image size).
//!
//! Iteration k draws its clips from the stream `("batch", k)` of the stage seed and nothing
//! else is random, so k iterations, a checkpoint, and more iterations equal one straight run.

use std::collections::BTreeMap;

use candle_core::{DType, Device, Tensor};
use train::checkpoint::{self as st, put, take, Tensors};
use train::loss::bce_with_logits;
use train::{rng, Adam, AdamConfig};

use super::data::{to_image, ClipStart, Sequences};
use super::{Architecture, Mode, ModelKind, VideoGan, STATE};

/// Errors of training and prediction.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    #[error("data: {0}")]
    Data(String),
    #[error("non-finite {what} at iteration {iteration}; training stopped")]
    NonFinite { what: &'static str, iteration: u64 },
}

impl From<train::Error> for TrainError {
    fn from(e: train::Error) -> Self {
        match e {
            train::Error::Candle(e) => TrainError::Candle(e),
            train::Error::Checkpoint(m) => TrainError::Checkpoint(m),
        }
    }
}

pub type Result<T> = std::result::Result<T, TrainError>;

/// The loss weights and optimizer settings of a run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrainConfig {
    pub batch_size: usize,
    pub lr_g: f64,
    pub lr_d: f64,
    /// λ_adv; 0 trains the generator alone (the "L2" ablation).
    pub adv: f64,
    /// λ_lp and p of the pixel loss mean |G − y|ᵖ (p is 1 or 2).
    pub lp: f64,
    pub p: u32,
    /// λ_state (single-frame model only).
    pub state: f64,
    /// Discriminator variables are clipped to ±clip after each of its steps (0: no clipping).
    pub clip: f64,
    /// Raw frames between two frames of a clip.
    pub frame_step: usize,
}

impl TrainConfig {
    /// The spec's settings for `model`.
    pub fn spec(model: ModelKind) -> Self {
        match model {
            ModelKind::SingleDna => Self {
                batch_size: 16,
                lr_g: 1e-3,
                lr_d: 1e-3,
                adv: 1.0,
                lp: 0.05,
                p: 1,
                state: 1.0,
                clip: 0.01,
                frame_step: 2,
            },
            ModelKind::MultiCdna | ModelKind::MultiDna => Self {
                batch_size: 16,
                lr_g: 2e-4,
                lr_d: 2e-4,
                adv: 1.0,
                lp: 1.0,
                p: 2,
                state: 0.0,
                clip: 0.01,
                frame_step: 2,
            },
        }
    }
}

/// The raw frames a training clip of `model` may start at, for sequences of `len` frames: the
/// single-frame pairs start at 6, 8, …, 18 (the spec's pairs for `frame_step` 2; in general
/// every `frame_step`-th frame from 6 up to 18 that leaves room for the target); the
/// multi-frame clips at any frame that leaves room for 6 frames.
pub fn clip_starts(model: ModelKind, len: usize, frame_step: usize) -> Vec<usize> {
    let span = (model.context() + model.predicted() - 1) * frame_step;
    let fits = |t: usize| t + span < len;
    match model {
        ModelKind::SingleDna => (6..=18).step_by(frame_step.max(1)).filter(|&t| fits(t)).collect(),
        ModelKind::MultiCdna | ModelKind::MultiDna => (0..len).filter(|&t| fits(t)).collect(),
    }
}

/// One row of the training log.
#[derive(Clone, Debug, PartialEq)]
pub struct LogRow {
    /// 1-based: iterations done after this one.
    pub iteration: u64,
    /// The generator's whole loss and its terms (the adversarial term only when λ_adv > 0).
    pub loss_g: f64,
    pub loss_lp: f64,
    pub loss_state: Option<f64>,
    pub loss_adv: Option<f64>,
    /// The discriminator's loss and mean D(x) on the true and the predicted future (absent
    /// without a discriminator).
    pub loss_d: Option<f64>,
    pub d_real: Option<f64>,
    pub d_fake: Option<f64>,
}

/// A model, its optimizers and the iteration count.
pub struct VideoTrainer {
    pub model: Box<dyn VideoGan + Send>,
    pub adam_g: Adam,
    pub adam_d: Adam,
    pub iteration: u64,
    pub seed: u64,
    pub config: TrainConfig,
    device: Device,
}

fn scalar(t: &Tensor) -> Result<f64> {
    Ok(t.to_dtype(DType::F64)?.to_scalar::<f64>()?)
}

fn mean_sigmoid(logits: &Tensor) -> Result<f64> {
    scalar(&candle_nn::ops::sigmoid(logits)?.mean_all()?)
}

impl VideoTrainer {
    /// A fresh model of `arch` initialized from `seed`.
    pub fn new(
        arch: &Architecture,
        seed: u64,
        config: TrainConfig,
        device: Device,
    ) -> Result<Self> {
        let model = super::build(arch, seed, &device)?;
        Self::with_model(model, seed, config, device)
    }

    /// A trainer around an already built `model`.
    pub fn with_model(
        model: Box<dyn VideoGan + Send>,
        seed: u64,
        config: TrainConfig,
        device: Device,
    ) -> Result<Self> {
        let adam_g = Adam::new(model.generator_vars().to_vec(), AdamConfig::gan(config.lr_g))?;
        let adam_d = Adam::new(model.discriminator_vars().to_vec(), AdamConfig::gan(config.lr_d))?;
        Ok(Self { model, adam_g, adam_d, iteration: 0, seed, config, device })
    }

    pub fn architecture(&self) -> &Architecture {
        self.model.architecture()
    }

    fn check(&self, v: f64, what: &'static str) -> Result<f64> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(TrainError::NonFinite { what, iteration: self.iteration + 1 })
        }
    }

    /// The clip starts of this iteration's batch.
    pub fn draw(&self, data: &Sequences) -> Result<Vec<ClipStart>> {
        let kind = self.architecture().model;
        let starts = clip_starts(kind, data.min_len(), self.config.frame_step);
        if starts.is_empty() || data.sequences.is_empty() {
            return Err(TrainError::Data(format!(
                "no {} training clip fits sequences of {} frames with frame_step {}",
                kind.name(),
                data.min_len(),
                self.config.frame_step
            )));
        }
        if data.resolution != self.architecture().resolution {
            return Err(TrainError::Data(format!(
                "the frames are {0}×{0} but the model is {1}×{1}",
                data.resolution,
                self.architecture().resolution
            )));
        }
        let mut r = rng::stream(self.seed, "batch", self.iteration);
        Ok(data.draw(&mut r, self.config.batch_size, &starts))
    }

    /// One training iteration on this iteration's clips.
    pub fn train_step(&mut self, data: &Sequences) -> Result<LogRow> {
        let starts = self.draw(data)?;
        let kind = self.architecture().model;
        let len = kind.context() + kind.predicted();
        let clip = data.clips(&starts, len, self.config.frame_step, &self.device)?;
        self.train_step_on(&clip)
    }

    /// [`VideoTrainer::train_step`] on a given batch of clips.
    pub fn train_step_on(&mut self, clip: &super::Clip) -> Result<LogRow> {
        let c = self.config;
        let kind = self.architecture().model;
        let (ctx, pred) = (kind.context(), kind.predicted());
        let future = clip.frames.narrow(1, ctx, pred)?;
        let predicted = self.model.generate(clip, Mode::Train)?;
        let (mut loss_d, mut d_real, mut d_fake) = (None, None, None);
        if c.adv > 0.0 {
            let lr = self.model.discriminate(clip, &future, Mode::Train, false)?;
            let lf =
                self.model.discriminate(clip, &predicted.frames.detach(), Mode::Train, false)?;
            let loss = (bce_with_logits(&lr, 0.9)? + bce_with_logits(&lf, 0.0)?)?;
            loss_d = Some(self.check(scalar(&loss)?, "discriminator loss")?);
            d_real = Some(mean_sigmoid(&lr)?);
            d_fake = Some(mean_sigmoid(&lf)?);
            self.adam_d.step(&loss.backward()?)?;
            self.clip_discriminator()?;
        }
        let diff = (&predicted.frames - &future)?;
        let lp = match c.p {
            1 => diff.abs()?.mean_all()?,
            _ => diff.sqr()?.mean_all()?,
        };
        let loss_lp = self.check(scalar(&lp)?, "pixel loss")?;
        let mut loss = (lp * c.lp)?;
        let mut loss_state = None;
        if let (Some(states), true) = (&predicted.states, c.state > 0.0) {
            let truth = clip.state_actions.narrow(1, ctx, pred)?.narrow(2, 0, STATE)?;
            let l = (states - truth)?.sqr()?.mean_all()?;
            loss_state = Some(self.check(scalar(&l)?, "state loss")?);
            loss = (loss + (l * c.state)?)?;
        }
        let mut loss_adv = None;
        if c.adv > 0.0 {
            let lg = self.model.discriminate(clip, &predicted.frames, Mode::Train, true)?;
            let l = bce_with_logits(&lg, 1.0)?;
            loss_adv = Some(self.check(scalar(&l)?, "adversarial loss")?);
            loss = (loss + (l * c.adv)?)?;
        }
        let loss_g = self.check(scalar(&loss)?, "generator loss")?;
        self.adam_g.step(&loss.backward()?)?;
        self.iteration += 1;
        Ok(LogRow {
            iteration: self.iteration,
            loss_g,
            loss_lp,
            loss_state,
            loss_adv,
            loss_d,
            d_real,
            d_fake,
        })
    }

    /// Clips every discriminator variable but the batch norms' to ±`clip`.
    fn clip_discriminator(&self) -> Result<()> {
        let c = self.config.clip;
        if c <= 0.0 {
            return Ok(());
        }
        for (name, var) in self.model.discriminator_vars() {
            if !name.contains(".bn") {
                var.set(&var.as_tensor().clamp(-c, c)?)?;
            }
        }
        Ok(())
    }

    /// The whole state: weights, running statistics, both optimizers' moments and steps.
    pub fn checkpoint(&self) -> Result<Checkpoint> {
        let mut tensors = Tensors::new();
        for (name, var) in self.model.generator_vars().iter().chain(self.model.discriminator_vars())
        {
            put(&mut tensors, name.clone(), var.as_tensor())?;
        }
        for (name, buf) in self.model.buffers() {
            put(&mut tensors, name, &buf)?;
        }
        self.adam_g.save_moments(&mut tensors)?;
        self.adam_d.save_moments(&mut tensors)?;
        Ok(Checkpoint {
            architecture: self.architecture().clone(),
            iteration: self.iteration,
            seed: self.seed,
            frame_step: self.config.frame_step,
            generator_steps: self.adam_g.step,
            discriminator_steps: self.adam_d.step,
            tensors,
        })
    }

    /// Replaces the whole state by `ck`'s (of this architecture), keeping this trainer's seed
    /// and configuration. On an error (another architecture, a missing or misshapen tensor)
    /// the trainer is unchanged.
    pub fn restore(&mut self, ck: &Checkpoint) -> Result<()> {
        if &ck.architecture != self.architecture() {
            return Err(TrainError::Checkpoint(format!(
                "its architecture {:?} is not this run's {:?}",
                ck.architecture,
                self.architecture()
            )));
        }
        let mut wanted: Vec<(String, Vec<usize>)> = Vec::new();
        for (name, var) in self.model.generator_vars().iter().chain(self.model.discriminator_vars())
        {
            let dims = var.as_tensor().dims().to_vec();
            for prefix in ["", "adam.m.", "adam.v."] {
                wanted.push((format!("{prefix}{name}"), dims.clone()));
            }
        }
        for (name, buf) in self.model.buffers() {
            wanted.push((name, buf.dims().to_vec()));
        }
        for (name, dims) in &wanted {
            match ck.tensors.get(name) {
                None => return Err(bad(format!("tensor `{name}` is missing"))),
                Some((shape, _)) if shape != dims => {
                    return Err(bad(format!(
                        "tensor `{name}` has shape {shape:?} but the architecture needs {dims:?}"
                    )))
                }
                Some(_) => {}
            }
        }
        self.load(ck)
    }

    /// A trainer in the state of `ck`, continued with `seed` and `config`.
    pub fn from_checkpoint(
        ck: &Checkpoint,
        seed: u64,
        config: TrainConfig,
        device: Device,
    ) -> Result<Self> {
        let mut t = Self::new(&ck.architecture, seed, config, device)?;
        t.restore(ck)?;
        Ok(t)
    }

    fn load(&mut self, ck: &Checkpoint) -> Result<()> {
        let device = self.device.clone();
        let get =
            |name: &str, want: &[usize]| take(&ck.tensors, name, want, &device, "the architecture");
        for (name, var) in self.model.generator_vars().iter().chain(self.model.discriminator_vars())
        {
            var.set(&get(name, var.as_tensor().dims())?)?;
        }
        for (name, buf) in self.model.buffers() {
            let v = get(&name, buf.dims())?;
            self.model.set_buffer(&name, v);
        }
        self.adam_g.load_moments(&ck.tensors, "the architecture")?;
        self.adam_d.load_moments(&ck.tensors, "the architecture")?;
        self.adam_g.step = ck.generator_steps;
        self.adam_d.step = ck.discriminator_steps;
        self.iteration = ck.iteration;
        Ok(())
    }
}

/// The value of a video checkpoint's `format` metadata key.
pub const FORMAT: &str = "pipeline-video/1";

/// A video model's training state in host memory, as safetensors: every variable and running
/// statistic by its name, `adam.m.<name>` and `adam.v.<name>` for every learned variable, and
/// the metadata `format`, `architecture` (JSON), `iteration`, `seed`, `frame_step` (of the
/// training clips, the default of prediction), `adam.generator.step` and
/// `adam.discriminator.step`.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    pub architecture: Architecture,
    pub iteration: u64,
    pub seed: u64,
    pub frame_step: usize,
    pub generator_steps: u64,
    pub discriminator_steps: u64,
    pub tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

fn bad(message: impl Into<String>) -> TrainError {
    TrainError::Checkpoint(message.into())
}

impl Checkpoint {
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let arch = serde_json::to_string(&self.architecture).map_err(|e| bad(e.to_string()))?;
        let progress = st::Progress {
            iteration: self.iteration,
            seed: self.seed,
            generator_steps: self.generator_steps,
            discriminator_steps: self.discriminator_steps,
        };
        let extra = [("frame_step", self.frame_step.to_string())];
        Ok(st::write_training(&self.tensors, FORMAT, arch, &progress, &extra)?)
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let (tensors, meta, progress) =
            st::read_training(bytes, FORMAT, " (not a video model's checkpoint)")?;
        let architecture: Architecture = serde_json::from_str(st::meta(&meta, "architecture")?)
            .map_err(|e| bad(format!("architecture: {e}")))?;
        Ok(Self {
            architecture,
            iteration: progress.iteration,
            seed: progress.seed,
            frame_step: st::meta_u64(&meta, "frame_step")? as usize,
            generator_steps: progress.generator_steps,
            discriminator_steps: progress.discriminator_steps,
            tensors,
        })
    }
}

/// The actions a prediction is given.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Probe {
    /// The recorded actions.
    True,
    /// The commanded displacement reversed: a' = s − (a − s), with s the (predicted) state.
    Reversed,
    /// The commanded displacement doubled: a' = s + 2·(a − s).
    Double,
}

impl Probe {
    pub fn name(self) -> &'static str {
        match self {
            Probe::True => "true",
            Probe::Reversed => "reversed",
            Probe::Double => "double",
        }
    }

    fn apply(self, state: &[f32], action: &[f32]) -> [f32; STATE] {
        let k = match self {
            Probe::True => return action.try_into().expect("5 numbers"),
            Probe::Reversed => -1.0,
            Probe::Double => 2.0,
        };
        std::array::from_fn(|i| state[i] + k * (action[i] - state[i]))
    }
}

/// What to predict.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PredictConfig {
    /// The last observed raw frame.
    pub start: usize,
    /// Predictions per sequence (the single-frame model predicts recursively; the multi-frame
    /// models predict their 4 at once, so `steps` must be 4 or less for them).
    pub steps: usize,
    pub frame_step: usize,
    /// Sequences per forward pass.
    pub batch: usize,
}

/// One predicted frame (HWC bytes).
#[derive(Clone, Debug, PartialEq)]
pub struct Predicted {
    pub seq_id: u32,
    pub probe: Probe,
    pub context_t: usize,
    pub t: usize,
    pub step: usize,
    pub image: Vec<u8>,
    /// The predicted state at `t` (single-frame model).
    pub state: Option<[f32; STATE]>,
}

/// The predictions of `model` in evaluation mode for every sequence of `data` under `probe`:
/// frames `start + s·frame_step` for s = 1…steps.
///
/// The single-frame model starts from the observed frame and state at `start` and feeds back
/// its predicted frame (unquantized) and state; its action at step s is the recorded action for
/// the jump to raw frame `start + s·frame_step` (changed by `probe` relative to the predicted
/// state). The multi-frame models observe `start − frame_step` and `start` and read the
/// recorded state-actions of their four steps (they have no state head to feed back).
pub fn predict(
    model: &mut dyn VideoGan,
    data: &Sequences,
    config: &PredictConfig,
    probe: Probe,
    device: &Device,
) -> Result<Vec<Predicted>> {
    let kind = model.architecture().model;
    let (ctx, pred) = (kind.context(), kind.predicted());
    let fs = config.frame_step.max(1);
    let first = config.start.checked_sub((ctx - 1) * fs).ok_or_else(|| {
        TrainError::Data(format!(
            "start {} leaves no room for {ctx} context frames {fs} apart",
            config.start
        ))
    })?;
    let span = if kind == ModelKind::SingleDna { config.steps } else { pred };
    let last = config.start + span * fs;
    if last >= data.min_len() {
        return Err(TrainError::Data(format!(
            "predicting {} steps of {fs} frames from frame {} needs frame {last}, but the sequences have {} frames",
            config.steps,
            config.start,
            data.min_len()
        )));
    }
    if kind != ModelKind::SingleDna && (config.steps > pred || probe != Probe::True) {
        return Err(TrainError::Data(format!(
            "the {} model predicts at most {pred} steps with the true actions",
            kind.name()
        )));
    }
    let r = data.resolution;
    let mut out = Vec::new();
    let indices: Vec<usize> = (0..data.sequences.len()).collect();
    for chunk in indices.chunks(config.batch.max(1)) {
        let starts: Vec<ClipStart> =
            chunk.iter().map(|&index| ClipStart { index, t0: first }).collect();
        if kind == ModelKind::SingleDna {
            let mut clip = data.clips(&starts, 2, fs, device)?;
            let mut states: Vec<[f32; STATE]> =
                chunk.iter().map(|&i| data.sequences[i].states[config.start]).collect();
            for step in 1..=config.steps {
                let t = config.start + step * fs;
                let mut sa = Vec::with_capacity(chunk.len() * 20);
                for (k, &i) in chunk.iter().enumerate() {
                    let action = probe.apply(&states[k], &data.sequences[i].actions[t - 1]);
                    sa.extend_from_slice(&states[k]);
                    sa.extend_from_slice(&action);
                    sa.extend_from_slice(&[0.0; 2 * STATE]);
                }
                clip.state_actions = Tensor::from_vec(sa, (chunk.len(), 2, 2 * STATE), device)?;
                let p = model.generate(&clip, Mode::Eval)?;
                let frames = p.frames.narrow(1, 0, 1)?;
                let values = frames.flatten_all()?.to_vec1::<f32>()?;
                let next: Vec<f32> = match &p.states {
                    Some(s) => s.flatten_all()?.to_vec1::<f32>()?,
                    None => {
                        return Err(TrainError::Data(
                            "the single-frame model has no state head".into(),
                        ))
                    }
                };
                for (k, &i) in chunk.iter().enumerate() {
                    let px = 3 * r * r;
                    states[k] = next[k * STATE..(k + 1) * STATE].try_into().expect("5 numbers");
                    out.push(Predicted {
                        seq_id: data.sequences[i].seq_id,
                        probe,
                        context_t: config.start,
                        t,
                        step,
                        image: to_image(&values[k * px..(k + 1) * px], r, r),
                        state: Some(states[k]),
                    });
                }
                let rest = clip.frames.narrow(1, 1, 1)?;
                clip.frames = Tensor::cat(&[frames, rest], 1)?;
            }
        } else {
            let clip = data.clips(&starts, ctx + pred, fs, device)?;
            let p = model.generate(&clip, Mode::Eval)?;
            let values = p.frames.flatten_all()?.to_vec1::<f32>()?;
            let px = 3 * r * r;
            for (k, &i) in chunk.iter().enumerate() {
                for step in 1..=config.steps {
                    let at = (k * pred + step - 1) * px;
                    out.push(Predicted {
                        seq_id: data.sequences[i].seq_id,
                        probe,
                        context_t: config.start,
                        t: config.start + step * fs,
                        step,
                        image: to_image(&values[at..at + px], r, r),
                        state: None,
                    });
                }
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use candle_core::Var;

    use super::super::data::Sequence;
    use super::super::{Clip, Predicted as Generated};
    use super::*;

    /// A model with known outputs: G(x) = x·gw + gb with gw = 1, gb = 0.1 at the start, the
    /// state head returns the action times gs = 1; D(x, y) = da·mean(y) + db. A batch-norm
    /// named variable (never clipped) sits in D.
    struct Mock {
        arch: Architecture,
        g: Vec<(String, Var)>,
        d: Vec<(String, Var)>,
    }

    fn var(v: f32) -> Var {
        Var::from_tensor(&Tensor::new(&[v], &Device::Cpu).unwrap()).unwrap()
    }

    impl Mock {
        fn boxed() -> Box<dyn VideoGan + Send> {
            Box::new(Mock {
                arch: Architecture::spec(ModelKind::SingleDna),
                g: vec![
                    ("generator.w".into(), var(1.0)),
                    ("generator.b".into(), var(0.1)),
                    ("generator.s".into(), var(1.0)),
                ],
                d: vec![
                    ("discriminator.a".into(), var(0.5)),
                    ("discriminator.b".into(), var(-0.2)),
                    ("discriminator.bn1.weight".into(), var(5.0)),
                ],
            })
        }
        fn t(v: &[(String, Var)], i: usize, frozen: bool) -> Tensor {
            if frozen {
                v[i].1.as_detached_tensor()
            } else {
                v[i].1.as_tensor().clone()
            }
        }
    }

    impl VideoGan for Mock {
        fn architecture(&self) -> &Architecture {
            &self.arch
        }
        fn generate(&mut self, clip: &Clip, _: Mode) -> candle_core::Result<Generated> {
            let x = clip.frames.narrow(1, 0, 1)?;
            let frames = x
                .broadcast_mul(&Self::t(&self.g, 0, false))?
                .broadcast_add(&Self::t(&self.g, 1, false))?;
            let states = clip
                .state_actions
                .narrow(1, 0, 1)?
                .narrow(2, STATE, STATE)?
                .broadcast_mul(&Self::t(&self.g, 2, false))?;
            Ok(Generated { frames, states: Some(states) })
        }
        fn discriminate(
            &mut self,
            _: &Clip,
            future: &Tensor,
            _: Mode,
            frozen: bool,
        ) -> candle_core::Result<Tensor> {
            let m = future.flatten_from(1)?.mean(1)?;
            m.broadcast_mul(&Self::t(&self.d, 0, frozen))?
                .broadcast_add(&Self::t(&self.d, 1, frozen))
        }
        fn generator_vars(&self) -> &[(String, Var)] {
            &self.g
        }
        fn discriminator_vars(&self) -> &[(String, Var)] {
            &self.d
        }
        fn buffers(&self) -> Vec<(String, Tensor)> {
            Vec::new()
        }
        fn set_buffer(&mut self, _: &str, _: Tensor) -> bool {
            false
        }
    }

    fn data() -> Sequences {
        let r = 64;
        let seqs = (0..3u32)
            .map(|id| {
                let len = 24;
                let images =
                    (0..len * r * r * 3).map(|i| ((i as u32 * 31 + id * 7) % 251) as u8).collect();
                let states =
                    (0..len).map(|t| [0.01 * t as f32, 0.5, 0.1, 0.0, id as f32]).collect();
                let actions =
                    (0..len).map(|t| [0.01 * (t + 1) as f32, 0.52, 0.1, 0.0, id as f32]).collect();
                Sequence { seq_id: 10 + id, images, states, actions }
            })
            .collect();
        Sequences::new(r, seqs).unwrap()
    }

    fn trainer(config: TrainConfig) -> VideoTrainer {
        VideoTrainer::with_model(Mock::boxed(), 7, config, Device::Cpu).unwrap()
    }

    fn config() -> TrainConfig {
        TrainConfig { batch_size: 4, clip: 0.3, ..TrainConfig::spec(ModelKind::SingleDna) }
    }

    fn values(v: &[(String, Var)]) -> Vec<f32> {
        v.iter()
            .map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap()[0])
            .collect()
    }

    #[test]
    fn the_first_losses_are_the_direct_computations() {
        let data = data();
        for p in [1, 2] {
            let mut t = trainer(TrainConfig { p, ..config() });
            let starts = t.draw(&data).unwrap();
            assert!(starts.iter().all(|s| [6, 8, 10, 12, 14, 16, 18].contains(&s.t0)));
            let clip = data.clips(&starts, 2, 2, &Device::Cpu).unwrap();
            let f = clip.frames.flatten_from(2).unwrap().to_vec3::<f32>().unwrap();
            let sa = clip.state_actions.to_vec3::<f32>().unwrap();
            let (mut lp, mut ls, mut n) = (0.0f64, 0.0f64, 0.0);
            for (clip_f, clip_sa) in f.iter().zip(&sa) {
                for (x, y) in clip_f[0].iter().zip(&clip_f[1]) {
                    let e = (*x as f64 + 0.1f32 as f64 - *y as f64).abs();
                    lp += if p == 1 { e } else { e * e };
                    n += 1.0;
                }
                for i in 0..STATE {
                    ls += ((clip_sa[0][STATE + i] - clip_sa[1][i]) as f64).powi(2);
                }
            }
            let row = t.train_step(&data).unwrap();
            assert!((row.loss_lp - lp / n).abs() < 1e-5, "p {p}: {} vs {}", row.loss_lp, lp / n);
            let ls = ls / (4.0 * STATE as f64);
            assert!((row.loss_state.unwrap() - ls).abs() < 1e-6 * (1.0 + ls));
            let adv = row.loss_adv.unwrap();
            let want = 0.05 * row.loss_lp + row.loss_state.unwrap() + adv;
            assert!((row.loss_g - want).abs() < 1e-5, "{} vs {want}", row.loss_g);
            assert_eq!(row.iteration, 1);
        }
    }

    #[test]
    fn clipping_bounds_the_discriminator_but_not_its_batch_norms() {
        let mut t = trainer(TrainConfig { clip: 0.01, ..config() });
        t.train_step(&data()).unwrap();
        let d = values(t.model.discriminator_vars());
        assert!(d[0].abs() <= 0.01 && d[1].abs() <= 0.01, "{d:?}");
        assert!(d[2] > 4.0, "the batch norm's γ is not clipped: {d:?}");
        assert_eq!(t.adam_d.step, 1);
    }

    #[test]
    fn the_l2_ablation_never_touches_the_discriminator() {
        let mut t = trainer(TrainConfig { adv: 0.0, ..config() });
        let before = values(t.model.discriminator_vars());
        let row = t.train_step(&data()).unwrap();
        assert_eq!(values(t.model.discriminator_vars()), before);
        assert_eq!((row.loss_d, row.loss_adv, row.d_real), (None, None, None));
        assert_eq!(t.adam_d.step, 0);
        assert_ne!(values(t.model.generator_vars()), [1.0, 0.1, 1.0]);
    }

    #[test]
    fn resuming_from_a_checkpoint_gives_the_bytes_of_a_straight_run() {
        let data = data();
        let mut straight = trainer(config());
        for _ in 0..4 {
            straight.train_step(&data).unwrap();
        }
        let want = straight.checkpoint().unwrap().to_bytes().unwrap();
        let mut first = trainer(config());
        for _ in 0..2 {
            first.train_step(&data).unwrap();
        }
        let ck = Checkpoint::from_bytes(&first.checkpoint().unwrap().to_bytes().unwrap()).unwrap();
        let mut resumed = trainer(config());
        resumed.restore(&ck).unwrap();
        assert_eq!(resumed.iteration, 2);
        for _ in 0..2 {
            resumed.train_step(&data).unwrap();
        }
        assert_eq!(resumed.checkpoint().unwrap().to_bytes().unwrap(), want);
        assert_ne!(ck.to_bytes().unwrap(), want);
    }

    /// The same with the real models at a tiny width (batch norms, both Adams, clipping).
    #[test]
    fn real_models_resume_to_the_bytes_of_a_straight_run() {
        let data = data();
        for model in [ModelKind::SingleDna, ModelKind::MultiCdna] {
            let arch = Architecture { width: 0.0625, cdna_k: 4, ..Architecture::spec(model) };
            let config = TrainConfig { batch_size: 2, ..TrainConfig::spec(model) };
            let fresh = || VideoTrainer::new(&arch, 5, config, Device::Cpu).unwrap();
            let mut straight = fresh();
            for _ in 0..3 {
                straight.train_step(&data).unwrap();
            }
            let want = straight.checkpoint().unwrap().to_bytes().unwrap();
            let mut first = fresh();
            first.train_step(&data).unwrap();
            let bytes = first.checkpoint().unwrap().to_bytes().unwrap();
            let mut resumed = VideoTrainer::from_checkpoint(
                &Checkpoint::from_bytes(&bytes).unwrap(),
                5,
                config,
                Device::Cpu,
            )
            .unwrap();
            for _ in 0..2 {
                resumed.train_step(&data).unwrap();
            }
            assert_eq!(resumed.checkpoint().unwrap().to_bytes().unwrap(), want, "{model:?}");
        }
    }

    #[test]
    fn a_checkpoint_that_does_not_fit_leaves_the_trainer_unchanged() {
        let mut t = trainer(config());
        t.train_step(&data()).unwrap();
        let good = t.checkpoint().unwrap();
        let mut missing = good.clone();
        missing.tensors.remove("adam.v.discriminator.b");
        let mut other = trainer(config());
        let before = other.checkpoint().unwrap();
        let e = other.restore(&missing).unwrap_err().to_string();
        assert!(e.contains("tensor `adam.v.discriminator.b` is missing"), "{e}");
        let mut wide = good.clone();
        wide.architecture.width = 0.5;
        assert!(other.restore(&wide).unwrap_err().to_string().contains("architecture"));
        assert_eq!(other.checkpoint().unwrap(), before);
        other.restore(&good).unwrap();
        assert_eq!(other.checkpoint().unwrap(), good);
    }

    #[test]
    fn recursive_prediction_feeds_back_frames_and_states_under_each_probe() {
        let data = data();
        let mut model = Mock::boxed();
        let config = PredictConfig { start: 6, steps: 3, frame_step: 2, batch: 2 };
        let seq = &data.sequences[1];
        for probe in [Probe::True, Probe::Reversed, Probe::Double] {
            let out = predict(model.as_mut(), &data, &config, probe, &Device::Cpu).unwrap();
            assert_eq!(out.len(), 3 * 3);
            let mine: Vec<&Predicted> = out.iter().filter(|p| p.seq_id == 11).collect();
            assert_eq!(
                mine.iter().map(|p| (p.step, p.t, p.context_t)).collect::<Vec<_>>(),
                [(1, 8, 6), (2, 10, 6), (3, 12, 6)]
            );
            let mut state = seq.states[6];
            for p in &mine {
                // The mock adds 0.1 a step to the fed-back frame: 0.1·step·127.5 levels.
                let px = 5;
                let want = ((seq.images[6 * 64 * 64 * 3 + px] as f32 / 127.5 - 1.0
                    + 0.1 * p.step as f32
                    + 1.0)
                    * 127.5)
                    .round()
                    .clamp(0.0, 255.0) as u8;
                assert!(
                    p.image[px].abs_diff(want) <= 1,
                    "{probe:?} step {}: {} vs {want}",
                    p.step,
                    p.image[px]
                );
                let a = seq.actions[p.t - 1];
                let k = match probe {
                    Probe::True => None,
                    Probe::Reversed => Some(-1.0),
                    Probe::Double => Some(2.0),
                };
                let next: [f32; 5] = match k {
                    None => a,
                    Some(k) => std::array::from_fn(|i| state[i] + k * (a[i] - state[i])),
                };
                let got = p.state.unwrap();
                for i in 0..5 {
                    assert!(
                        (got[i] - next[i]).abs() < 1e-6,
                        "{probe:?} step {}: {got:?} vs {next:?}",
                        p.step
                    );
                }
                state = next;
            }
        }
        let late = PredictConfig { start: 20, ..config };
        let e = predict(model.as_mut(), &data, &late, Probe::True, &Device::Cpu).unwrap_err();
        assert!(e.to_string().contains("needs frame 26, but the sequences have 24 frames"), "{e}");
    }
}
