//! The GAN family of stage kinds: `train_gan`, `pg_finetune` and `sample` (thin adapters around
//! the `gan` crate) and the black-box quality functions of the finetune (`quality`), plus what
//! they share: dataset conversion, checkpoint reading, optimizer checks, and the GAN's side of
//! the resumable driver (checkpoint and log table as the saved state).

pub mod pg_finetune;
pub mod quality;
pub mod sample;
pub mod train_gan;

use arrow::record_batch::RecordBatch;
use engine::artifact::{parquet_to_table, table_to_parquet};
use engine::{Artifact, Context, Outputs, ParamError, StageError};
use gan::{Architecture, Checkpoint, Dataset, LogRow, PgState, Trainer};
use train::driver::Training;

use crate::artifacts::log::{log_rows, log_table};
use crate::artifacts::voxels::{pack_bits, Voxels};
use crate::artifacts::LOG;
use crate::training::EngineHost;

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

/// The finetune's carried state and how to read a saved one back (for a run with the same
/// options).
pub(crate) struct Carried<'a> {
    pub state: PgState,
    pub decode: &'a dyn Fn(&[u8]) -> gan::Result<PgState>,
}

/// Run `iterations` steps with progress through [`train::driver::drive`], then the checkpoint
/// and log outputs. `pg` is the finetune's carried state (running baseline, surrogate), `None`
/// for `train_gan`; the finetune's log has its extra columns.
///
/// When the engine asks for it ([`Context::save_due`]), the trainer's checkpoint (and the
/// finetune's carried state) and the log so far are saved as the state to resume from; a later
/// run of the same key that finds such a state continues from it. Training resumes exactly (the
/// noise and batches of an iteration depend only on the seed and the iteration), so the outputs
/// are byte for byte those of an uninterrupted run.
pub(crate) fn drive<F>(
    trainer: &mut Trainer,
    iterations: u64,
    ctx: &Context,
    pg: Option<Carried<'_>>,
    step: F,
) -> Result<Outputs, StageError>
where
    F: FnMut(&mut Trainer, Option<&mut PgState>) -> gan::Result<LogRow>,
{
    let mut run = GanRun { trainer, pg, step };
    let rows = train::driver::drive(&mut run, iterations, &EngineHost(ctx))?;
    let bytes = run.trainer.checkpoint().and_then(|c| c.to_bytes()).map_err(StageError::other)?;
    Ok(Outputs::from([
        ("checkpoint".to_string(), Artifact::File(bytes)),
        ("log".to_string(), Artifact::Table(run.table(&rows)?)),
    ]))
}

/// A GAN trainer and its step as the driver's model: the checkpoint (and, for the finetune,
/// its carried state) is the state, the log table as Parquet the log.
struct GanRun<'a, F> {
    trainer: &'a mut Trainer,
    pg: Option<Carried<'a>>,
    step: F,
}

impl<F> GanRun<'_, F> {
    fn table(&self, rows: &[LogRow]) -> Result<RecordBatch, StageError> {
        log_table(rows, self.pg.is_some()).map_err(StageError::other)
    }
}

impl<F> Training<StageError> for GanRun<'_, F>
where
    F: FnMut(&mut Trainer, Option<&mut PgState>) -> gan::Result<LogRow>,
{
    type Row = LogRow;
    type State = (Checkpoint, Option<PgState>);

    fn iteration(&self) -> u64 {
        self.trainer.iteration
    }

    fn step(&mut self) -> Result<LogRow, StageError> {
        let state = self.pg.as_mut().map(|c| &mut c.state);
        (self.step)(self.trainer, state).map_err(StageError::other)
    }

    fn describe(&self, row: &LogRow) -> String {
        let mut text = format!(
            "it {} loss_d {:.4} loss_g {:.4} d_real {:.3} d_fake {:.3}",
            row.iteration, row.loss_d, row.loss_g, row.d_real, row.d_fake
        );
        if let Some(q) = row.quality_mean {
            text.push_str(&format!(" quality {q:.4}"));
        }
        text
    }

    /// `train_gan`: the checkpoint. The finetune: the checkpoint's length (u64, little-endian),
    /// the checkpoint, then the carried state.
    fn save(&self) -> Result<Vec<u8>, StageError> {
        let ck = self.trainer.checkpoint().and_then(|c| c.to_bytes()).map_err(StageError::other)?;
        match &self.pg {
            None => Ok(ck),
            Some(c) => {
                let extra = c.state.to_bytes().map_err(StageError::other)?;
                Ok([(ck.len() as u64).to_le_bytes().as_slice(), &ck, &extra].concat())
            }
        }
    }

    fn decode(&self, bytes: &[u8]) -> Result<(Checkpoint, Option<PgState>), String> {
        let ck = |b: &[u8]| Checkpoint::from_bytes(b).map_err(|e| e.to_string());
        match &self.pg {
            None => Ok((ck(bytes)?, None)),
            Some(c) => {
                let (len, rest) = bytes.split_first_chunk::<8>().ok_or("it is too short")?;
                let len = usize::try_from(u64::from_le_bytes(*len)).map_err(|e| e.to_string())?;
                let (a, b) = rest.split_at_checked(len).ok_or("it is too short")?;
                Ok((ck(a)?, Some((c.decode)(b).map_err(|e| e.to_string())?)))
            }
        }
    }

    fn state_iteration(state: &(Checkpoint, Option<PgState>)) -> u64 {
        state.0.iteration
    }

    fn restore(&mut self, (ck, pg): (Checkpoint, Option<PgState>)) -> Result<(), String> {
        self.trainer.restore(&ck).map_err(|e| e.to_string())?;
        if let (Some(c), Some(state)) = (self.pg.as_mut(), pg) {
            c.state = state;
        }
        Ok(())
    }

    fn encode_log(&self, rows: &[LogRow]) -> Result<Vec<u8>, StageError> {
        table_to_parquet(&self.table(rows)?, &LOG).map_err(StageError::other)
    }

    fn decode_log(&self, bytes: &[u8]) -> Result<Vec<LogRow>, String> {
        let (log, _) = parquet_to_table(bytes.to_vec()).map_err(|e| e.to_string())?;
        let want = self.table(&[]).map_err(|e| e.to_string())?;
        if log.schema() != want.schema() {
            return Err("its log has other columns".to_string());
        }
        log_rows(&log)
    }
}
