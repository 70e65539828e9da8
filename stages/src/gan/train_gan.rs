//! The `train_gan` stage kind: 3D-DCGAN training on a voxels table, from scratch or resumed
//! from a checkpoint (the spec's "Training").
//!
//! A batch larger than the dataset is drawn with replacement; otherwise a batch holds distinct
//! objects. Resuming with `iterations: N` runs N more iterations; the checkpoint's
//! architecture must equal the one the parameters describe.

use engine::{Context, Outputs, ParamError, Port, StageError, StageKind};
use gan::{Architecture, TrainConfig, Trainer};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{check_resolution, dataset, describe, drive, read_checkpoint, validate_optimizer};
use crate::artifacts::{CHECKPOINT, LOG, VOXELS};
use crate::training::DeviceKind;

/// The `train_gan` kind.
pub struct TrainGan;

/// The `with:` block of `train_gan`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TrainGanParams {
    /// Training iterations (more iterations when resuming).
    pub iterations: u64,
    /// Objects per batch (at least 2: minibatch discrimination needs pairs).
    pub batch_size: usize,
    /// Adam learning rate of the generator (β₁ = 0.5).
    pub lr_g: f64,
    /// Adam learning rate of the discriminator.
    pub lr_d: f64,
    /// The discriminator updates only while its accuracy on the batch is below this.
    pub d_accuracy_gate: f64,
    /// Size of the noise vector.
    pub z_dim: usize,
    /// Generator widths, log2(resolution/4) entries (the resolution is the data's).
    pub g_widths: Vec<usize>,
    /// Discriminator widths, log2(resolution/4) entries.
    pub d_widths: Vec<usize>,
    /// Minibatch-discrimination kernels B.
    pub mbd_kernels: usize,
    /// Minibatch-discrimination dimension per kernel C.
    pub mbd_kernel_dim: usize,
    /// Batch norm after the discriminator's first convolution.
    pub d_first_batch_norm: bool,
    /// `cpu` or `cuda`.
    pub device: DeviceKind,
}

impl Default for TrainGanParams {
    fn default() -> Self {
        let a = Architecture::paper();
        let c = TrainConfig::default();
        Self {
            iterations: 2000,
            batch_size: c.batch_size,
            lr_g: c.lr_g,
            lr_d: c.lr_d,
            d_accuracy_gate: c.d_accuracy_gate,
            z_dim: a.z_dim,
            g_widths: a.g_widths,
            d_widths: a.d_widths,
            mbd_kernels: a.mbd_kernels,
            mbd_kernel_dim: a.mbd_kernel_dim,
            d_first_batch_norm: a.d_first_batch_norm,
            device: DeviceKind::Cpu,
        }
    }
}

impl TrainGanParams {
    pub fn architecture(&self, resolution: usize) -> Architecture {
        Architecture {
            resolution,
            z_dim: self.z_dim,
            g_widths: self.g_widths.clone(),
            d_widths: self.d_widths.clone(),
            mbd_kernels: self.mbd_kernels,
            mbd_kernel_dim: self.mbd_kernel_dim,
            d_first_batch_norm: self.d_first_batch_norm,
        }
    }

    fn config(&self) -> TrainConfig {
        TrainConfig {
            batch_size: self.batch_size,
            lr_g: self.lr_g,
            lr_d: self.lr_d,
            d_accuracy_gate: self.d_accuracy_gate,
            ..TrainConfig::default()
        }
    }
}

impl StageKind for TrainGan {
    type Params = TrainGanParams;
    const KIND: &'static str = "train_gan";
    // 2: the log table lost its wall-time column. 3: Adam takes 1 − β₁ and 1 − β₂ in f64 (the
    // second moments, so the weights, change in their last bits).
    const VERSION: u32 = 3;
    const DOC: &'static str = "3D-DCGAN training on voxels (optionally resumed from a checkpoint)";
    const INPUTS: &'static [Port] = &[
        Port::new("data", VOXELS, "the training objects"),
        Port::optional("resume", CHECKPOINT, "a checkpoint to continue from"),
    ];
    const OUTPUTS: &'static [Port] = &[
        Port::new(
            "checkpoint",
            CHECKPOINT,
            "weights, batch-norm statistics, Adam state, iteration",
        ),
        Port::new("log", LOG, "one row per iteration"),
    ];

    fn needs(p: &Self::Params) -> engine::Needs {
        p.device.needs()
    }

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        validate_optimizer(p.batch_size, p.lr_g, p.lr_d, p.d_accuracy_gate)?;
        if p.g_widths.is_empty() || p.g_widths.len() != p.d_widths.len() {
            return Err(ParamError::new(
                "g_widths",
                "g_widths and d_widths need the same, non-zero number of entries",
            ));
        }
        for (name, v) in [
            ("z_dim", p.z_dim),
            ("mbd_kernels", p.mbd_kernels),
            ("mbd_kernel_dim", p.mbd_kernel_dim),
        ] {
            if v == 0 {
                return Err(ParamError::new(name, "must be positive"));
            }
        }
        if p.g_widths.contains(&0) || p.d_widths.contains(&0) {
            return Err(ParamError::new("g_widths", "widths must be positive"));
        }
        p.device.validate("device")
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let data = dataset(ctx, "data")?;
        let arch = p.architecture(data.resolution());
        let config = p.config();
        let device = p.device.device()?;
        let mut trainer = match ctx.optional_file("resume") {
            Some(bytes) => {
                let ck = read_checkpoint(bytes, "resume")?;
                check_resolution(&ck.architecture, &data)?;
                if ck.architecture != arch {
                    return Err(StageError::other(gan::GanError::ArchitectureMismatch {
                        checkpoint: describe(&ck.architecture),
                        requested: describe(&arch),
                    }));
                }
                Trainer::from_checkpoint(&ck, ctx.seed(), &config, device)
                    .map_err(StageError::other)?
            }
            None => {
                arch.check().map_err(|e| StageError::bad_input("data", e))?;
                Trainer::new(arch, ctx.seed(), &config, device).map_err(StageError::other)?
            }
        };
        drive(&mut trainer, p.iterations, ctx, None, |t, _| t.train_step(&data, &config))
    }
}
