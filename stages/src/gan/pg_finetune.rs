//! The `pg_finetune` stage kind: the paper's Algorithm 1 and, in the same loop, its control and
//! the variants the paper proposes (§5–6). From a trained checkpoint, each iteration generates a
//! batch, scores every object with the configured quality function (in parallel, not
//! differentiated), weights the generator's loss per object, updates the generator, then the
//! discriminator. The noise, the real batches and every other draw depend only on the seed and
//! the iteration, whatever the parameters, so two finetunes that differ in `weights:` differ in
//! the weights alone: `weights: constant` is the plain continuation the paper compares against,
//! with the quality still computed and logged. What each parameter computes, and where each
//! variant of the game settles, is derived in `stages/gan/src/pg.md`. The log adds per
//! iteration the batch quality's mean and std, the correlation of D(G(z)) with it, the weights'
//! effective batch size and mean, and the surrogate's correlation.

use engine::{Context, Outputs, ParamError, Port, StageError, StageKind};
use gan::{
    DLoss, DUpdate, Objective, PgOptions, PgState, QualityMode, Scored, SurrogateConfig,
    SurrogateOptions, SurrogateUse, TrainConfig, Trainer, Weights,
};
use geometry::Grid;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::quality::Quality;
use super::{check_resolution, dataset, drive, read_checkpoint, validate_optimizer, Carried};
use crate::artifacts::{CHECKPOINT, LOG, VOXELS};
use crate::training::DeviceKind;

/// The `pg_finetune` kind.
pub struct PgFinetune;

/// Which way the quality is pushed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ObjectiveParam {
    #[default]
    Minimize,
    Maximize,
}

/// How the generator's per-object weights are made from the batch's qualities.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum WeightsParam {
    /// clip(1 ∓ z, 0, 2), z the batch-standardized quality (the paper's equation 10).
    #[default]
    Paper,
    /// All 1: the plain continuation, in the same loop (the control).
    Constant,
    /// The paper's weights permuted within the batch: the same distribution, no link to q.
    Shuffled,
    /// 1 ∓ (2r/(m−1) − 1) from the rank r of the quality in the batch (mean 1, in [0, 2]).
    Rank,
    /// exp(∓β z) normalized to mean 1 (`beta`).
    Exponential,
    /// clip(1 ∓ (q − b)/s, 0, 2) against a running baseline b, s² (`baseline_decay`).
    Advantage,
}

/// When the discriminator updates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum DUpdateParam {
    /// Every iteration (Algorithm 1).
    #[default]
    Always,
    /// Only while its accuracy on the batch is below `d_accuracy_gate` (3D-GAN's rule).
    Gated,
}

/// The discriminator's loss.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum DiscriminatorParam {
    /// BCE(D(x_real), 0.8) + BCE(D(G(z)), 0), as in plain training (Algorithm 1).
    #[default]
    Plain,
    /// The fake term weighted by the generator's weights (§5.1 read literally; its fixed point
    /// is p_g ∝ p_data/w, against the objective: see pg.md).
    Weighted,
    /// The real term importance-weighted towards the tilted data distribution w·p_data (the
    /// weight rule on the union of real and generated qualities; scores the real batch too).
    Importance,
}

/// Which generator outputs the quality scores.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum QualityModeParam {
    /// The train-mode objects the generator step differentiates (Algorithm 1's x_g).
    #[default]
    Train,
    /// G(z) in evaluation mode, as `sample` makes them (one more generator forward).
    Eval,
}

/// Whether and how the learned surrogate's prediction enters the weights.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum SurrogateMode {
    /// No surrogate.
    #[default]
    Off,
    /// The prediction replaces the black-box quality in the weights.
    Replace,
    /// The weights use (1 − blend)·q + blend·prediction.
    Blend,
}

/// The `surrogate` block: a small 3-D conv net trained online on the black-box scores (§6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SurrogateParams {
    /// `off`, `replace` or `blend`.
    pub mode: SurrogateMode,
    /// Channels of its convolutions (kernel 4, stride 2: each halves the resolution).
    pub widths: Vec<usize>,
    /// Adam learning rate.
    pub lr: f64,
    /// Adam steps on each scored batch.
    pub steps: usize,
    /// Batches it trains on before its prediction enters the weights.
    pub warmup: u64,
    /// The prediction's share in `blend` mode, in [0, 1].
    pub blend: f64,
}

impl Default for SurrogateParams {
    fn default() -> Self {
        let c = SurrogateConfig::default();
        Self {
            mode: SurrogateMode::Off,
            widths: c.widths,
            lr: c.lr,
            steps: c.steps,
            warmup: 20,
            blend: 0.5,
        }
    }
}

/// The `with:` block of `pg_finetune`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct PgFinetuneParams {
    /// Finetune iterations.
    pub iterations: u64,
    /// Objects per batch (at least 2).
    pub batch_size: usize,
    /// Adam learning rate of the generator.
    pub lr_g: f64,
    /// Adam learning rate of the discriminator.
    pub lr_d: f64,
    /// `always` (the discriminator updates every iteration, Algorithm 1) or `gated` (only while
    /// its batch accuracy is below `d_accuracy_gate`, the 3D-GAN rule `train_gan` keeps).
    pub d_update: DUpdateParam,
    /// With `d_update: gated`: the discriminator updates only while its accuracy is below this.
    pub d_accuracy_gate: f64,
    /// `minimize` or `maximize` the quality.
    pub objective: ObjectiveParam,
    /// `paper`, `constant` (the control), `shuffled`, `rank`, `exponential` or `advantage`.
    pub weights: WeightsParam,
    /// `weights: exponential`: β in exp(∓β z) (positive).
    pub beta: f64,
    /// `weights: advantage`: how much of the running baseline stays each iteration, in [0, 1).
    pub baseline_decay: f64,
    /// `plain`, `weighted` (fake term × w) or `importance` (real term importance-weighted).
    pub discriminator: DiscriminatorParam,
    /// Which objects the quality scores: `train` (batch-norm batch statistics, the objects the
    /// gradient is taken through) or `eval` (running statistics, as sampled).
    pub quality_mode: QualityModeParam,
    /// The quality function and its parameters (`kind: occupancy`, `components`, `grasp`); for
    /// `grasp`, `grasp.grasps` sets the grasps per object of the finetune's quality,
    /// independently of the evaluation's `grasp_quality` stage.
    pub quality: Quality,
    /// The learned surrogate of the quality (`mode: off` by default).
    pub surrogate: SurrogateParams,
    /// `cpu` or `cuda`.
    pub device: DeviceKind,
}

impl Default for PgFinetuneParams {
    fn default() -> Self {
        let c = TrainConfig::default();
        Self {
            iterations: 500,
            batch_size: c.batch_size,
            lr_g: c.lr_g,
            lr_d: c.lr_d,
            d_update: DUpdateParam::Always,
            d_accuracy_gate: c.d_accuracy_gate,
            objective: ObjectiveParam::Minimize,
            weights: WeightsParam::Paper,
            beta: 1.0,
            baseline_decay: 0.9,
            discriminator: DiscriminatorParam::Plain,
            quality_mode: QualityModeParam::Train,
            quality: Quality::default(),
            surrogate: SurrogateParams::default(),
            device: DeviceKind::Cpu,
        }
    }
}

impl PgFinetuneParams {
    /// The finetune's variant as the `gan` crate takes it.
    pub fn options(&self) -> PgOptions {
        PgOptions {
            objective: match self.objective {
                ObjectiveParam::Minimize => Objective::Minimize,
                ObjectiveParam::Maximize => Objective::Maximize,
            },
            weights: match self.weights {
                WeightsParam::Paper => Weights::Paper,
                WeightsParam::Constant => Weights::Constant,
                WeightsParam::Shuffled => Weights::Shuffled,
                WeightsParam::Rank => Weights::Rank,
                WeightsParam::Exponential => Weights::Exponential { beta: self.beta },
                WeightsParam::Advantage => Weights::Advantage { decay: self.baseline_decay },
            },
            d_update: match self.d_update {
                DUpdateParam::Always => DUpdate::Always,
                DUpdateParam::Gated => DUpdate::Gated,
            },
            discriminator: match self.discriminator {
                DiscriminatorParam::Plain => DLoss::Plain,
                DiscriminatorParam::Weighted => DLoss::Weighted,
                DiscriminatorParam::Importance => DLoss::Importance,
            },
            quality_mode: match self.quality_mode {
                QualityModeParam::Train => QualityMode::Train,
                QualityModeParam::Eval => QualityMode::Eval,
            },
            surrogate: {
                let s = &self.surrogate;
                let config = SurrogateConfig { widths: s.widths.clone(), lr: s.lr, steps: s.steps };
                let use_ = match s.mode {
                    SurrogateMode::Off => None,
                    SurrogateMode::Replace => Some(SurrogateUse::Replace),
                    SurrogateMode::Blend => Some(SurrogateUse::Blend { lambda: s.blend }),
                };
                use_.map(|use_| SurrogateOptions { config, use_, warmup: s.warmup })
            },
        }
    }
}

/// The seed of the real objects' quality calls (`discriminator: importance`): the stage seed
/// with fixed bits flipped, so that a real and a generated object of the same batch index never
/// share their grasp sampling.
const REAL_SEED_MASK: u64 = 0x7265_616c_6f62_6a73;

impl StageKind for PgFinetune {
    type Params = PgFinetuneParams;
    const KIND: &'static str = "pg_finetune";
    // 2: the log table lost its wall-time column. 3: `weights`, `d_update` (default `always`,
    // was the gate), `discriminator`, `quality_mode`, `surrogate`; the log's diagnostics.
    // 4: Adam (the GAN's and the surrogate's) takes 1 − β₁ and 1 − β₂ in f64.
    const VERSION: u32 = 4;
    const DOC: &'static str =
        "policy-gradient finetune of a trained GAN by a black-box quality (Algorithm 1), its constant-weight control and the paper's proposed variants";
    const INPUTS: &'static [Port] = &[
        Port::new("checkpoint", CHECKPOINT, "the trained GAN to start from"),
        Port::new("data", VOXELS, "the real objects for the discriminator"),
    ];
    const OUTPUTS: &'static [Port] = &[
        Port::new("checkpoint", CHECKPOINT, "the finetuned GAN"),
        Port::new(
            "log",
            LOG,
            "one row per iteration, with the quality's mean and std, corr(D(G(z)), q), the effective batch size, the mean weight",
        ),
    ];

    fn needs(p: &Self::Params) -> engine::Needs {
        p.device.needs()
    }

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        validate_optimizer(p.batch_size, p.lr_g, p.lr_d, p.d_accuracy_gate)?;
        if !(p.beta.is_finite() && p.beta > 0.0) {
            return Err(ParamError::new("beta", "must be a positive number"));
        }
        if !(0.0..1.0).contains(&p.baseline_decay) {
            return Err(ParamError::new("baseline_decay", "must lie in [0, 1)"));
        }
        let s = &p.surrogate;
        if s.widths.is_empty() || s.widths.contains(&0) {
            return Err(ParamError::new("surrogate.widths", "needs at least one positive width"));
        }
        if !(s.lr.is_finite() && s.lr > 0.0) {
            return Err(ParamError::new("surrogate.lr", "must be a positive number"));
        }
        if s.steps == 0 {
            return Err(ParamError::new("surrogate.steps", "must be positive"));
        }
        if !(0.0..=1.0).contains(&s.blend) {
            return Err(ParamError::new("surrogate.blend", "must lie in [0, 1]"));
        }
        p.device.validate("device")
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let data = dataset(ctx, "data")?;
        let ck = read_checkpoint(ctx.file("checkpoint")?, "checkpoint")?;
        check_resolution(&ck.architecture, &data)?;
        let config = TrainConfig {
            batch_size: p.batch_size,
            lr_g: p.lr_g,
            lr_d: p.lr_d,
            d_accuracy_gate: p.d_accuracy_gate,
            ..TrainConfig::default()
        };
        let device = p.device.device()?;
        let mut trainer = Trainer::from_checkpoint(&ck, ctx.seed(), &config, device.clone())
            .map_err(StageError::other)?;
        let opts = p.options();
        let n = ck.architecture.resolution;
        let seed = ctx.seed();
        let state = PgState::new(&opts, n, seed, &device)
            .map_err(|e| StageError::failed(format!("surrogate: {e}")))?;
        let decode = |b: &[u8]| PgState::from_bytes(b, &opts, n, seed, &device);
        let m = p.batch_size as u64;
        let quality = &p.quality;
        let score = move |s: Scored, densities: &[f32]| -> f64 {
            let grid = Grid::from_vec(n, densities.to_vec())
                .expect("a res³ grid: this is a bug in pipeline");
            let id = (s.iteration * m + s.index as u64) as u32;
            let key = if s.real { seed ^ REAL_SEED_MASK } else { seed };
            quality.evaluate(&grid, key, id)
        };
        let carried = Carried { state, decode: &decode };
        drive(&mut trainer, p.iterations, ctx, Some(carried), |t, state| {
            let state = state.expect("the finetune carries its state: this is a bug in pipeline");
            t.pg_step(&data, &config, &opts, state, &score)
        })
    }
}
