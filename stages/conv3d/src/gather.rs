//! The convolutions as candle tensor ops (gather + GEMM), for devices where the CPU kernel of
//! [`crate::op`] does not run: on CUDA every step (the gather, the GEMM through cuBLAS, the sum
//! over taps) stays on the device, and candle's autograd differentiates it.
//!
//! With `T` taps, `P` big-side and `Q` small-side voxels per channel:
//! - the convolution gathers the big side into columns `(N, C_in·T, Q)` through one index of
//!   length `T·Q` into the flattened big side (an appended zero voxel stands for the padding)
//!   and multiplies by the weight `(C_out, C_in·T)`;
//! - its adjoint (the transposed convolution) multiplies by the weight's transpose into columns
//!   `(N, C_in·T, Q)` and gathers them back: for every tap and big-side voxel the one column
//!   entry that lands there (or the zero), summed over the taps. A gather, not a scatter, so
//!   that every output element is written by one thread.
//!
//! The indices depend only on the geometry; they are built on the host once per geometry and
//! device and kept.

use crate::geom::Geometry;
use candle_core::{DeviceLocation, Result, Tensor};
use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};

/// Which of the two indices.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Index {
    /// For tap `t` and small-side voxel `q`: the big-side voxel read (or `P`, the zero).
    Columns,
    /// For tap `t` and big-side voxel `b`: the column entry `t·Q + q` written there (or `T·Q`).
    Adjoint,
}

/// Along axis `a`, the big-side position that small-side position `o` and tap `t` read, if it
/// lies inside the big side.
fn read(g: &Geometry, a: usize, o: usize, t: usize) -> Option<usize> {
    let i = (o * g.stride[a] + t * g.dilation[a]).checked_sub(g.padding[a])?;
    (i < g.big[a]).then_some(i)
}

/// Along axis `a`, the small-side position whose tap `t` reads big-side position `i`, if any.
fn written_by(g: &Geometry, a: usize, i: usize, t: usize) -> Option<usize> {
    let o = (i + g.padding[a]).checked_sub(t * g.dilation[a])?;
    (o % g.stride[a] == 0 && o / g.stride[a] < g.small[a]).then_some(o / g.stride[a])
}

/// Row-major flat index of `p` in a volume of size `size`.
fn flat(p: [usize; 3], size: [usize; 3]) -> usize {
    (p[0] * size[1] + p[1]) * size[2] + p[2]
}

/// Every position of a volume of size `size`, in row-major order.
fn positions(size: [usize; 3]) -> impl Iterator<Item = [usize; 3]> {
    (0..size[0])
        .flat_map(move |d| (0..size[1]).flat_map(move |h| (0..size[2]).map(move |w| [d, h, w])))
}

/// The index of `which` for `g`, as `u32` values.
fn build(g: &Geometry, which: Index) -> Vec<u32> {
    let (taps, p, q) = (g.taps(), g.big_len(), g.small_len());
    let mut out = Vec::with_capacity(taps * if which == Index::Columns { q } else { p });
    for t in positions(g.k) {
        match which {
            Index::Columns => out.extend(positions(g.small).map(|o| {
                let at = |a| read(g, a, o[a], t[a]);
                match (at(0), at(1), at(2)) {
                    (Some(d), Some(h), Some(w)) => flat([d, h, w], g.big),
                    _ => p,
                }
            })),
            Index::Adjoint => out.extend(positions(g.big).map(|i| {
                let from = |a| written_by(g, a, i[a], t[a]);
                match (from(0), from(1), from(2)) {
                    (Some(d), Some(h), Some(w)) => flat(t, g.k) * q + flat([d, h, w], g.small),
                    _ => taps * q,
                }
            })),
        }
    }
    out.into_iter().map(|v| v as u32).collect()
}

type Key = (Geometry, Index, DeviceLocation);

/// The index of `which` for `g` on `like`'s device, built on first use.
fn index(g: &Geometry, which: Index, like: &Tensor) -> Result<Tensor> {
    static KEPT: OnceLock<Mutex<HashMap<Key, Tensor>>> = OnceLock::new();
    let key = (*g, which, like.device().location());
    let kept = KEPT.get_or_init(Default::default);
    if let Some(t) = kept.lock().expect("conv3d index lock").get(&key) {
        return Ok(t.clone());
    }
    let values = build(g, which);
    let len = values.len();
    let t = Tensor::from_vec(values, len, like.device())?;
    let mut kept = kept.lock().expect("conv3d index lock");
    // A model has a few dozen geometries; a bound keeps a sweep over many from piling up.
    if kept.len() >= 256 {
        kept.clear();
    }
    kept.insert(key, t.clone());
    Ok(t)
}

/// `t` `(N, C, n)` with one zero appended along the last axis: `(N, C, n + 1)`.
fn with_zero(t: &Tensor) -> Result<Tensor> {
    let (n, c, _) = t.dims3()?;
    Tensor::cat(&[t, &Tensor::zeros((n, c, 1), t.dtype(), t.device())?], 2)
}

/// `u32` indices need values below 2³²; the column and adjoint indices hold at most `T·Q` and
/// `P`.
fn check_size(g: &Geometry) -> Result<()> {
    let largest = (g.taps() * g.small_len()).max(g.big_len());
    if largest >= u32::MAX as usize {
        candle_core::bail!(
            "conv3d: a volume of {largest} voxel-taps is too large for the device path"
        );
    }
    Ok(())
}

/// The convolution of `x` `(N, cin, big)` with `w` `(cout, cin, k)`: `(N, cout, small)`.
pub(crate) fn fwd(x: &Tensor, w: &Tensor, g: &Geometry) -> Result<Tensor> {
    check_size(g)?;
    let n = x.dim(0)?;
    let x = with_zero(&x.reshape((n, g.cin, g.big_len()))?)?;
    let cols = x.index_select(&index(g, Index::Columns, &x)?, 2)?;
    let cols = cols.reshape((n, g.col_rows(), g.small_len()))?;
    let w = w.reshape((g.cout, g.col_rows()))?;
    let [d, h, wd] = g.small;
    w.broadcast_matmul(&cols)?.reshape((n, g.cout, d, h, wd))
}

/// The adjoint in its input of [`fwd`]: `y` `(N, cout, small)` with `w` `(cout, cin, k)` to
/// `(N, cin, big)` (the transposed convolution).
pub(crate) fn bwd_data(y: &Tensor, w: &Tensor, g: &Geometry) -> Result<Tensor> {
    check_size(g)?;
    let n = y.dim(0)?;
    let y = y.reshape((n, g.cout, g.small_len()))?;
    let wt = w.reshape((g.cout, g.col_rows()))?.t()?.contiguous()?;
    let cols = wt.broadcast_matmul(&y)?.reshape((n, g.cin, g.taps() * g.small_len()))?;
    let cols = with_zero(&cols)?;
    let spread = cols.index_select(&index(g, Index::Adjoint, &cols)?, 2)?;
    let [d, h, wd] = g.big;
    spread.reshape((n, g.cin, g.taps(), g.big_len()))?.sum(2)?.reshape((n, g.cin, d, h, wd))
}
