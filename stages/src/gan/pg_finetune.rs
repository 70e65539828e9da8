//! The `pg_finetune` stage kind: the paper's Algorithm 1. From a trained checkpoint, each
//! iteration generates a batch, scores every object with the configured quality function
//! (in parallel, not differentiated), weights the generator's loss per object by
//! wᵢ = clip(1 ∓ zᵢ, 0, 2) with zᵢ the batch-standardized quality (all 1 when the qualities are
//! equal), updates the generator, then the discriminator as in plain training. The log adds the
//! batch's quality mean and std per iteration.

use engine::{Context, Outputs, ParamError, Port, StageError, StageKind};
use gan::{Objective, TrainConfig, Trainer};
use geometry::Grid;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::quality::Quality;
use super::{check_resolution, dataset, drive, read_checkpoint, validate_optimizer};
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
    /// The discriminator updates only while its accuracy on the batch is below this.
    pub d_accuracy_gate: f64,
    /// `minimize` or `maximize` the quality.
    pub objective: ObjectiveParam,
    /// The quality function and its parameters (`kind: occupancy`).
    pub quality: Quality,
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
            d_accuracy_gate: c.d_accuracy_gate,
            objective: ObjectiveParam::Minimize,
            quality: Quality::default(),
            device: DeviceKind::Cpu,
        }
    }
}

impl StageKind for PgFinetune {
    type Params = PgFinetuneParams;
    const KIND: &'static str = "pg_finetune";
    // 2: the log table lost its wall-time column.
    const VERSION: u32 = 2;
    const DOC: &'static str =
        "policy-gradient finetune of a trained GAN by a black-box quality (Algorithm 1)";
    const INPUTS: &'static [Port] = &[
        Port::new("checkpoint", CHECKPOINT, "the trained GAN to start from"),
        Port::new("data", VOXELS, "the real objects for the discriminator"),
    ];
    const OUTPUTS: &'static [Port] = &[
        Port::new("checkpoint", CHECKPOINT, "the finetuned GAN"),
        Port::new("log", LOG, "one row per iteration, with the quality's mean and std"),
    ];

    fn needs(p: &Self::Params) -> engine::Needs {
        p.device.needs()
    }

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        validate_optimizer(p.batch_size, p.lr_g, p.lr_d, p.d_accuracy_gate)?;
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
        let mut trainer = Trainer::from_checkpoint(&ck, ctx.seed(), &config, p.device.device()?)
            .map_err(StageError::other)?;
        let objective = match p.objective {
            ObjectiveParam::Minimize => Objective::Minimize,
            ObjectiveParam::Maximize => Objective::Maximize,
        };
        let n = ck.architecture.resolution;
        let seed = ctx.seed();
        let m = p.batch_size as u64;
        let quality = &p.quality;
        let score = move |iteration: u64, index: usize, densities: &[f32]| -> f64 {
            let grid = Grid::from_vec(n, densities.to_vec())
                .expect("a res³ grid: this is a bug in pipeline");
            quality.evaluate(&grid, seed, (iteration * m + index as u64) as u32)
        };
        drive(&mut trainer, p.iterations, ctx, true, |t| {
            t.pg_step(&data, &config, objective, &score)
        })
    }
}
