//! Access to the data of CPU tensors, for the fused kernels of this crate.

use candle_core::{CpuStorage, Error, Layout, Result, Storage, Tensor, WithDType};

/// Call `f` with the contiguous data of `t` as `T` (copied to contiguous form first when
/// needed). Errors on tensors that do not live on the CPU or whose dtype is not `T`.
pub fn with_slice<T: WithDType, R>(t: &Tensor, f: impl FnOnce(&[T]) -> R) -> Result<R> {
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        Storage::Cpu(cs) => Ok(f(slice(cs, layout)?)),
        _ => Err(Error::Msg("fused kernel called on a non-cpu tensor".into())),
    }
}

/// The contiguous slice of `storage` described by `layout`, as `T`.
pub fn slice<'a, T: WithDType>(storage: &'a CpuStorage, layout: &Layout) -> Result<&'a [T]> {
    let data = storage.as_slice::<T>()?;
    let (a, b) = layout
        .contiguous_offsets()
        .ok_or_else(|| Error::Msg("fused kernel needs a contiguous input".into()))?;
    Ok(&data[a..b])
}
