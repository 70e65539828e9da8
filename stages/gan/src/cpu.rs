//! Access to the f32 data of CPU tensors, for the fused kernels of this crate.

use candle_core::{Error, Result, Storage, Tensor};

/// Call `f` with the contiguous f32 data of `t` (copied to contiguous form first when needed).
/// Errors on tensors that do not live on the CPU.
pub fn with_slice<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        Storage::Cpu(cs) => {
            let data = cs.as_slice::<f32>()?;
            let (a, b) = layout.contiguous_offsets().ok_or_else(|| {
                Error::Msg("tensor not contiguous: this is a bug in pipeline".into())
            })?;
            Ok(f(&data[a..b]))
        }
        _ => Err(Error::Msg("fused kernel called on a non-cpu tensor".into())),
    }
}

/// The contiguous slice of `storage` described by `layout`.
pub fn slice<'a>(
    storage: &'a candle_core::CpuStorage,
    layout: &candle_core::Layout,
) -> Result<&'a [f32]> {
    let data = storage.as_slice::<f32>()?;
    let (a, b) = layout
        .contiguous_offsets()
        .ok_or_else(|| Error::Msg("fused kernel needs a contiguous input".into()))?;
    Ok(&data[a..b])
}
