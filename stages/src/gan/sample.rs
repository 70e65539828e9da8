//! The `sample` stage kind: `count` objects from a checkpoint's generator in evaluation mode
//! (batch-norm running statistics), as density grids. Object i's noise depends only on (seed,
//! i), so the objects do not depend on the batch size.

use engine::{Context, Outputs, ParamError, Port, StageError, StageKind};
use gan::{TrainConfig, Trainer};
use geometry::Grid;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::read_checkpoint;
use crate::artifacts::voxels::Voxels;
use crate::artifacts::{CHECKPOINT, VOXELS};
use crate::training::DeviceKind;

/// The `sample` kind.
pub struct Sample;

/// The `with:` block of `sample`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SampleParams {
    /// Objects to generate (the paper: 567).
    pub count: u32,
    /// Objects per generator call.
    pub batch_size: usize,
    /// `cpu` or `cuda`.
    pub device: DeviceKind,
}

impl Default for SampleParams {
    fn default() -> Self {
        Self { count: 567, batch_size: 64, device: DeviceKind::Cpu }
    }
}

impl StageKind for Sample {
    type Params = SampleParams;
    const KIND: &'static str = "sample";
    const VERSION: u32 = 1;
    const DOC: &'static str = "objects from a GAN checkpoint's generator, as densities";
    const INPUTS: &'static [Port] = &[Port::new("checkpoint", CHECKPOINT, "a trained GAN")];
    const OUTPUTS: &'static [Port] = &[Port::new("voxels", VOXELS, "density grids, ids 0…count−1")];

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        if p.batch_size == 0 {
            return Err(ParamError::new("batch_size", "must be positive"));
        }
        p.device.validate("device")
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let ck = read_checkpoint(ctx.file("checkpoint")?, "checkpoint")?;
        let mut trainer =
            Trainer::from_checkpoint(&ck, ctx.seed(), &TrainConfig::default(), p.device.device()?)
                .map_err(StageError::other)?;
        let n = ck.architecture.resolution;
        let per = n * n * n;
        ctx.progress().set_total(p.count as u64);
        // Written chunk by chunk: memory grows with a chunk of samples (and a row group of the
        // table), not with `count`; the bytes are those of the whole table.
        let empty = Voxels::Density { resolution: n, grids: Vec::new() };
        let schema = empty.to_table().map_err(StageError::other)?.schema();
        let mut out = ctx.table_writer("voxels", VOXELS, schema)?;
        let chunk = p.batch_size.max(1) * 4;
        let mut start = 0usize;
        while start < p.count as usize {
            let k = chunk.min(p.count as usize - start);
            let values = trainer
                .sample_range(start, k, p.batch_size, ctx.seed())
                .map_err(StageError::other)?;
            let mut grids = Vec::with_capacity(k);
            for (i, v) in values.chunks(per).enumerate() {
                let id = (start + i) as u32;
                grids.push((
                    id,
                    Grid::from_vec(n, v.to_vec()).expect("res³ values: this is a bug in pipeline"),
                ));
            }
            let table =
                Voxels::Density { resolution: n, grids }.to_table().map_err(StageError::other)?;
            out.write(&table)?;
            ctx.progress().advance(k as u64);
            start += k;
        }
        out.finish()?;
        Ok(Outputs::new())
    }
}
