//! What every training kind shares, whatever its model family: the `device` parameter and the
//! engine's side of the `train` crate's resumable driver (a stage's [`Context`] as the driver's
//! [`Host`]: saved state, save interval, progress).

use std::time::Instant;

use arrow::record_batch::RecordBatch;
use engine::artifact::{parquet_to_table, table_to_parquet};
use engine::{Context, ParamError, StageError};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use train::driver::Host;

/// Where the networks run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum DeviceKind {
    /// The CPU (every core rayon has).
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

    pub(crate) fn device(self) -> Result<candle_core::Device, StageError> {
        match self {
            DeviceKind::Cpu => Ok(candle_core::Device::Cpu),
            DeviceKind::Cuda => candle_core::Device::new_cuda(0).map_err(StageError::other),
        }
    }
}

/// A stage's context as the host of [`train::driver::drive`].
pub(crate) struct EngineHost<'a>(pub &'a Context);

impl Host for EngineHost<'_> {
    type Error = StageError;

    fn resume_state(&self) -> Option<Vec<u8>> {
        self.0.resume_state()
    }

    fn save_due(&self, last_save: Instant) -> bool {
        self.0.save_due(last_save)
    }

    fn save_state(&self, state: &[u8]) -> Result<(), StageError> {
        self.0.save_state(state)
    }

    fn set_total(&self, total: u64) {
        self.0.progress().set_total(total)
    }

    fn advance(&self, delta: u64) {
        self.0.progress().advance(delta)
    }

    fn message(&self, text: &str) {
        self.0.progress().message(text)
    }
}

/// A training log table as the bytes the driver saves beside the model's state.
pub(crate) fn log_to_parquet(
    table: Result<RecordBatch, arrow::error::ArrowError>,
) -> Result<Vec<u8>, StageError> {
    table_to_parquet(&table.map_err(StageError::other)?, &crate::artifacts::LOG)
        .map_err(StageError::other)
}

/// The log table in bytes of [`log_to_parquet`].
pub(crate) fn log_from_parquet(bytes: &[u8]) -> Result<RecordBatch, String> {
    parquet_to_table(bytes.to_vec()).map(|(t, _)| t).map_err(|e| e.to_string())
}

/// A saved state that is a checkpoint of `format`, kept as its bytes (for models whose
/// `restore` reads bytes), or why it is not one.
pub(crate) fn checkpoint_state(bytes: &[u8], format: &str) -> Result<Vec<u8>, String> {
    train::checkpoint::read_training(bytes, format, "")
        .map(|_| bytes.to_vec())
        .map_err(|e| e.to_string())
}

/// The iteration of a checkpoint of `format` ([`checkpoint_state`] checked it already).
pub(crate) fn checkpoint_iteration(state: &[u8], format: &str) -> u64 {
    train::checkpoint::read_training(state, format, "").map(|(_, _, p)| p.iteration).unwrap_or(0)
}
