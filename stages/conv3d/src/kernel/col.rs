//! vol2col and col2vol on blocks of the col matrix.
//!
//! The col matrix of one sample has `cin · k³` rows, ordered `(ci, kd, kh, kw)` like the weight,
//! and one column per voxel `(od, oh, ow)` of the small side:
//! `col[(ci,kd,kh,kw), (od,oh,ow)] = x[ci, od·s−p+kd, oh·s−p+kh, ow·s−p+kw]` (zero in the
//! padding). The kernels never build it whole: a [`Block`] is a range of rows times a slab of
//! whole `od` planes, small enough to stay in the L2 cache next to the GEMM that consumes it.

use super::Elem;
use crate::geom::Geometry;
use std::ops::Range;

/// A block of the col matrix: rows `rows` and the columns of the `od` planes `planes`.
#[derive(Clone, Debug)]
pub(crate) struct Block {
    pub rows: Range<usize>,
    pub planes: Range<usize>,
}

/// The range of output positions `o < out_len` for which `o·stride + offset` lies in
/// `[0, len)`, where `offset = tap − padding` may be negative. Empty ranges come out as `(a, a)`.
fn valid_range(out_len: usize, len: usize, stride: usize, offset: isize) -> (usize, usize) {
    let lo = if offset >= 0 { 0 } else { offset.unsigned_abs().div_ceil(stride) };
    let last = len as isize - 1 - offset;
    let hi = if last < 0 { 0 } else { (last as usize / stride + 1).min(out_len) };
    (lo.min(hi), hi)
}

/// The taps `(ci, kd, kh, kw)` of a col row.
fn taps(row: usize, k: usize) -> (usize, usize, usize, usize) {
    (row / (k * k * k), (row / (k * k)) % k, (row / k) % k, row % k)
}

/// Fills `col` (`rows × planes·plane`, row-major) with the block `b` of sample `x`'s col matrix.
pub(crate) fn vol2col_block<T: Elem>(x: &[T], col: &mut [T], g: &Geometry, b: &Block) {
    let [d, h, w] = g.big;
    let [_, oh_n, ow_n] = g.small;
    let (k, s, p) = (g.k, g.stride, g.padding as isize);
    let plane = oh_n * ow_n;
    let ncols = b.planes.len() * plane;
    debug_assert_eq!(col.len(), b.rows.len() * ncols);
    for (row, out) in b.rows.clone().zip(col.chunks_exact_mut(ncols)) {
        let (ci, kd, kh, kw) = taps(row, k);
        let xc = &x[ci * d * h * w..(ci + 1) * d * h * w];
        let (d_lo, d_hi) = valid_range(g.small[0], d, s, kd as isize - p);
        let (h_lo, h_hi) = valid_range(oh_n, h, s, kh as isize - p);
        let (w_lo, w_hi) = valid_range(ow_n, w, s, kw as isize - p);
        for (od, oplane) in b.planes.clone().zip(out.chunks_exact_mut(plane)) {
            if od < d_lo || od >= d_hi {
                oplane.fill(T::ZERO);
                continue;
            }
            let id = (od * s) as isize + kd as isize - p;
            oplane[..h_lo * ow_n].fill(T::ZERO);
            oplane[h_hi * ow_n..].fill(T::ZERO);
            for oh in h_lo..h_hi {
                let ih = (oh * s) as isize + kh as isize - p;
                let orow = &mut oplane[oh * ow_n..(oh + 1) * ow_n];
                orow[..w_lo].fill(T::ZERO);
                orow[w_hi..].fill(T::ZERO);
                let iw0 = (w_lo * s) as isize + kw as isize - p;
                let start = (id as usize * h + ih as usize) * w + iw0 as usize;
                let dst = &mut orow[w_lo..w_hi];
                if s == 1 {
                    dst.copy_from_slice(&xc[start..start + dst.len()]);
                } else {
                    for (o, &v) in dst.iter_mut().zip(xc[start..].iter().step_by(s)) {
                        *o = v;
                    }
                }
            }
        }
    }
}

/// The adjoint of [`vol2col_block`]: adds every entry of the block `col` into the voxel of `x`
/// it was read from. `x` is accumulated into, not cleared.
pub(crate) fn col2vol_block<T: Elem>(col: &[T], x: &mut [T], g: &Geometry, b: &Block) {
    let [d, h, w] = g.big;
    let [_, oh_n, ow_n] = g.small;
    let (k, s, p) = (g.k, g.stride, g.padding as isize);
    let plane = oh_n * ow_n;
    let ncols = b.planes.len() * plane;
    debug_assert_eq!(col.len(), b.rows.len() * ncols);
    for (row, src) in b.rows.clone().zip(col.chunks_exact(ncols)) {
        let (ci, kd, kh, kw) = taps(row, k);
        let xc = &mut x[ci * d * h * w..(ci + 1) * d * h * w];
        let (d_lo, d_hi) = valid_range(g.small[0], d, s, kd as isize - p);
        let (h_lo, h_hi) = valid_range(oh_n, h, s, kh as isize - p);
        let (w_lo, w_hi) = valid_range(ow_n, w, s, kw as isize - p);
        for (od, splane) in b.planes.clone().zip(src.chunks_exact(plane)) {
            if od < d_lo || od >= d_hi {
                continue;
            }
            let id = (od * s) as isize + kd as isize - p;
            for oh in h_lo..h_hi {
                let ih = (oh * s) as isize + kh as isize - p;
                let srow = &splane[oh * ow_n + w_lo..oh * ow_n + w_hi];
                let iw0 = (w_lo * s) as isize + kw as isize - p;
                let start = (id as usize * h + ih as usize) * w + iw0 as usize;
                if s == 1 {
                    for (o, &v) in xc[start..start + srow.len()].iter_mut().zip(srow) {
                        *o += v;
                    }
                } else {
                    for (o, &v) in xc[start..].iter_mut().step_by(s).zip(srow) {
                        *o += v;
                    }
                }
            }
        }
    }
}
