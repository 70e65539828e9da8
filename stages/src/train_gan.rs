//! The `train_gan` stage kind: 3D-DCGAN training on a voxels table, from scratch or resumed
//! from a checkpoint (the spec's "Training"), plus the helpers that `pg_finetune` and `sample`
//! share with it (device choice, dataset conversion, checkpoint reading).
//!
//! A batch larger than the dataset is drawn with replacement; otherwise a batch holds distinct
//! objects. Resuming with `iterations: N` runs N more iterations; the checkpoint's
//! architecture must equal the one the parameters describe.

use std::time::Instant;

use arrow::compute::concat_batches;
use arrow::datatypes::Schema;
use arrow::record_batch::RecordBatch;
use engine::artifact::{parquet_to_table, table_to_parquet};
use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use gan::{Architecture, Checkpoint, Dataset, LogRow, TrainConfig, Trainer};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifacts::log::log_table;
use crate::artifacts::voxels::{pack_bits, Voxels};
use crate::artifacts::{CHECKPOINT, LOG, VOXELS};

/// The `train_gan` kind.
pub struct TrainGan;

/// Where the networks run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum DeviceKind {
    #[default]
    Cpu,
    /// candle's CUDA backend (GPU 0); needs the `cuda` cargo feature.
    Cuda,
}

impl DeviceKind {
    pub(crate) fn validate(self, path: &str) -> Result<(), ParamError> {
        if self == DeviceKind::Cuda && !cfg!(feature = "cuda") {
            return Err(ParamError::new(
                path,
                "device `cuda` needs a build with the `cuda` feature",
            ));
        }
        Ok(())
    }

    /// What a run on this device needs from a cluster node: a GPU for `cuda`.
    pub(crate) fn needs(self) -> engine::Needs {
        let gpus = u32::from(self == DeviceKind::Cuda);
        engine::Needs { gpus, ..engine::Needs::default() }
    }

    pub(crate) fn device(self) -> Result<gan::Device, StageError> {
        match self {
            DeviceKind::Cpu => Ok(gan::Device::Cpu),
            DeviceKind::Cuda => gan::Device::new_cuda(0).map_err(StageError::other),
        }
    }
}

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

/// Checks shared by the training kinds.
pub(crate) fn validate_optimizer(
    batch_size: usize,
    lr_g: f64,
    lr_d: f64,
    gate: f64,
) -> Result<(), ParamError> {
    if batch_size < 2 {
        return Err(ParamError::new(
            "batch_size",
            "must be at least 2 (minibatch discrimination needs pairs)",
        ));
    }
    for (name, lr) in [("lr_g", lr_g), ("lr_d", lr_d)] {
        if !(lr.is_finite() && lr > 0.0) {
            return Err(ParamError::new(name, "must be a positive number"));
        }
    }
    if !(0.0..=1.0).contains(&gate) {
        return Err(ParamError::new("d_accuracy_gate", "must lie in [0, 1]"));
    }
    Ok(())
}

/// The voxels at `port` as a training set.
pub(crate) fn dataset(ctx: &Context, port: &str) -> Result<Dataset, StageError> {
    let voxels = Voxels::from_table(ctx.table(port)?).map_err(|e| e.at_port(port))?;
    if voxels.is_empty() {
        return Err(StageError::bad_input(port, "the dataset is empty"));
    }
    let n = voxels.resolution();
    let bad = |e: gan::GanError| StageError::bad_input(port, e.to_string());
    match voxels {
        Voxels::Occupancy { grids, .. } => {
            let per = (n * n * n).div_ceil(8);
            let mut bytes = vec![0u8; per * grids.len()];
            for ((_, g), out) in grids.iter().zip(bytes.chunks_mut(per)) {
                pack_bits(g.as_slice(), out);
            }
            Dataset::from_bits(n, bytes).map_err(bad)
        }
        Voxels::Density { grids, .. } => {
            let mut values = Vec::with_capacity(grids.len() * n * n * n);
            for (_, g) in &grids {
                values.extend_from_slice(g.as_slice());
            }
            Dataset::from_densities(n, values).map_err(bad)
        }
    }
}

/// The checkpoint at `port`.
pub(crate) fn read_checkpoint(bytes: &[u8], port: &str) -> Result<Checkpoint, StageError> {
    Checkpoint::from_bytes(bytes).map_err(|e| StageError::bad_input(port, e.to_string()))
}

pub(crate) fn check_resolution(ck: &Architecture, data: &Dataset) -> Result<(), StageError> {
    if ck.resolution != data.resolution() {
        return Err(StageError::bad_input(
            "data",
            format!("the voxels are {}³ but the model is {}³", data.resolution(), ck.resolution),
        ));
    }
    Ok(())
}

/// Run `iterations` steps with progress, then the checkpoint and log outputs.
///
/// When the engine asks for it ([`Context::save_due`]), the trainer's checkpoint and the log
/// so far are saved as the state to resume from; a later run of the same key that finds such a
/// state continues from it. Training resumes exactly (the noise and batches of an iteration
/// depend only on the seed and the iteration), so the outputs are byte for byte those of an
/// uninterrupted run.
pub(crate) fn drive(
    trainer: &mut Trainer,
    iterations: u64,
    ctx: &Context,
    with_quality_std: bool,
    mut step: impl FnMut(&mut Trainer) -> gan::Result<LogRow>,
) -> Result<Outputs, StageError> {
    ctx.progress().set_total(iterations);
    let first = trainer.iteration;
    let table = |rows: &[LogRow]| log_table(rows, with_quality_std).map_err(StageError::other);
    // The log rows of an earlier, interrupted run of this stage, then this run's.
    let mut earlier = table(&[])?;
    if let Some(state) = ctx.resume_state() {
        match resume(trainer, &state, first, iterations, &earlier.schema()) {
            Ok(saved) => {
                earlier = saved;
                let done = earlier.num_rows() as u64;
                ctx.progress().message(&format!(
                    "resuming an interrupted run after {done} of {iterations} iterations"
                ));
                ctx.progress().advance(done);
            }
            Err(why) => ctx.progress().message(&format!(
                "not resuming from the saved state ({why}); starting from the beginning"
            )),
        }
    }
    let full_log = |rows: &[LogRow]| -> Result<RecordBatch, StageError> {
        concat_batches(&earlier.schema(), [&earlier, &table(rows)?]).map_err(StageError::other)
    };
    let mut rows = Vec::with_capacity(iterations as usize - earlier.num_rows());
    let mut last_save = Instant::now();
    let done = |rows: &[LogRow]| (earlier.num_rows() + rows.len()) as u64;
    while done(&rows) < iterations {
        let row = step(trainer).map_err(StageError::other)?;
        let mut text = format!(
            "it {} loss_d {:.4} loss_g {:.4} d_real {:.3} d_fake {:.3}",
            row.iteration, row.loss_d, row.loss_g, row.d_real, row.d_fake
        );
        if let Some(q) = row.quality_mean {
            text.push_str(&format!(" quality {q:.4}"));
        }
        ctx.progress().message(&text);
        ctx.progress().advance(1);
        rows.push(row);
        if done(&rows) < iterations && ctx.save_due(last_save) {
            let ck = trainer.checkpoint().and_then(|c| c.to_bytes()).map_err(StageError::other)?;
            let log = table_to_parquet(&full_log(&rows)?, &LOG).map_err(StageError::other)?;
            ctx.save_state(&encode_state(&ck, &log))?;
            last_save = Instant::now();
        }
    }
    let bytes = trainer.checkpoint().and_then(|c| c.to_bytes()).map_err(StageError::other)?;
    Ok(Outputs::from([
        ("checkpoint".to_string(), Artifact::File(bytes)),
        ("log".to_string(), Artifact::Table(full_log(&rows)?)),
    ]))
}

/// Restores `trainer` from a saved state of a run that started at iteration `first` and does
/// `iterations`; returns the log it had written, which must have the `schema` of this run's.
fn resume(
    trainer: &mut Trainer,
    state: &[u8],
    first: u64,
    iterations: u64,
    schema: &Schema,
) -> Result<RecordBatch, String> {
    let (ck, log) = decode_state(state).ok_or("it is damaged or of another version")?;
    let ck = Checkpoint::from_bytes(ck).map_err(|e| e.to_string())?;
    let (log, _) = parquet_to_table(log.to_vec()).map_err(|e| e.to_string())?;
    if log.schema().as_ref() != schema {
        return Err("its log has other columns".to_string());
    }
    let rows = log.num_rows() as u64;
    let done = ck.iteration.checked_sub(first).filter(|&d| d == rows && d <= iterations);
    if done.is_none() {
        return Err(format!(
            "it is at iteration {} with {rows} log rows, this run goes from {first} to {}",
            ck.iteration,
            first + iterations
        ));
    }
    trainer.restore(&ck).map_err(|e| e.to_string())?;
    Ok(log)
}

/// The first bytes of a saved training state (and its format version).
const STATE_MAGIC: &[u8; 16] = b"pipeline-train-2";

/// A saved training state: the magic, the checkpoint's length (u64, little-endian) and bytes,
/// then the log so far as Parquet (which keeps every float exactly).
fn encode_state(checkpoint: &[u8], log: &[u8]) -> Vec<u8> {
    [STATE_MAGIC.as_slice(), &(checkpoint.len() as u64).to_le_bytes(), checkpoint, log].concat()
}

/// The checkpoint and log bytes of [`encode_state`]; `None` for anything else.
fn decode_state(bytes: &[u8]) -> Option<(&[u8], &[u8])> {
    let (len, rest) = bytes.strip_prefix(STATE_MAGIC.as_slice())?.split_first_chunk::<8>()?;
    rest.split_at_checked(usize::try_from(u64::from_le_bytes(*len)).ok()?)
}

impl StageKind for TrainGan {
    type Params = TrainGanParams;
    const KIND: &'static str = "train_gan";
    // 2: the log table lost its wall-time column.
    const VERSION: u32 = 2;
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
        drive(&mut trainer, p.iterations, ctx, false, |t| t.train_step(&data, &config))
    }
}

/// An architecture with its tensor shapes, for mismatch errors.
pub(crate) fn describe(a: &Architecture) -> String {
    let shapes: Vec<String> = a
        .tensor_shapes()
        .into_iter()
        .filter(|(n, _)| n.ends_with("weight") && !n.contains(".bn"))
        .map(|(n, s)| format!("{n} {s:?}"))
        .collect();
    format!(
        "(resolution {}, z_dim {}, g_widths {:?}, d_widths {:?}, mbd {}×{}, first-layer batch norm {}; {})",
        a.resolution,
        a.z_dim,
        a.g_widths,
        a.d_widths,
        a.mbd_kernels,
        a.mbd_kernel_dim,
        a.d_first_batch_norm,
        shapes.join(", ")
    )
}
