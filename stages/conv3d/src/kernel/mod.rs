//! CPU kernels: the three batched convolution maps as blocked vol2col + GEMM.
//!
//! Every kernel works on contiguous NCDHW slices; `W` is the `(cout, cin·k³)` weight matrix and
//! `col(x)` the col matrix of [`col`]. The maps are
//! `conv_fwd: y = W · col(x)`, `conv_bwd_data: x = col2vol(Wᵀ · y)` and
//! `conv_bwd_weight: W = Σ_b y_b · col(x_b)ᵀ`.
//! The col matrix is produced block by block (a row range times a slab of output planes, about
//! [`BLOCK_ELEMS`] elements) into one reused scratch buffer per thread, so it stays in L2 and is
//! never allocated whole.
//!
//! Parallelism is over the batch: each rayon task takes a contiguous chunk of samples and runs
//! single-threaded GEMMs. Every output element is computed by one sequential code path whose
//! order depends on the shapes alone, never on the thread count; the weight gradient, the only
//! reduction over the batch, sums fixed groups of samples ([`WGRAD_GROUPS`], fixed by the batch
//! size) and adds the group partials in group order.

mod col;

use crate::geom::Geometry;
use col::{col2vol_block, vol2col_block, Block};
use gemm::Parallelism;
use rayon::prelude::*;

/// Element types the kernels support (f32 and f64, the types `gemm` multiplies natively).
pub(crate) trait Elem:
    Copy + Send + Sync + Default + PartialEq + std::ops::AddAssign + 'static
{
    const ZERO: Self;
    const ONE: Self;
}

impl Elem for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
}

impl Elem for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
}

/// Number of groups the batch is split into for the weight gradient's reduction. It is a
/// constant so that the summation order depends on the batch size only, never on the threads.
const WGRAD_GROUPS: usize = 8;

/// Target size (elements) of one block of the col matrix.
const BLOCK_ELEMS: usize = 64 * 1024;

/// At most this many columns (small-side voxels) per block.
const BLOCK_COLS: usize = 2048;

/// The block sizes for a geometry: output planes per slab and col rows per block.
fn block_shape(g: &Geometry) -> (usize, usize) {
    let plane = (g.small[1] * g.small[2]).max(1);
    let planes = (BLOCK_COLS / plane).max(1).min(g.small[0].max(1));
    let rows = (BLOCK_ELEMS / (planes * plane)).max(16).min(g.col_rows().max(1));
    (planes, rows)
}

/// All blocks of the col matrix, slab-major (all row blocks of the first slab first).
fn blocks(g: &Geometry) -> Vec<Block> {
    let (sp, sr) = block_shape(g);
    let (nplanes, nrows) = (g.small[0], g.col_rows());
    let mut out = Vec::new();
    for p0 in (0..nplanes).step_by(sp) {
        for r0 in (0..nrows).step_by(sr) {
            out.push(Block { rows: r0..(r0 + sr).min(nrows), planes: p0..(p0 + sp).min(nplanes) });
        }
    }
    out
}

/// A matrix operand: base pointer with row and column strides (in elements).
#[derive(Clone, Copy)]
struct Mat<T> {
    ptr: *const T,
    rs: isize,
    cs: isize,
}

/// `dst (m×n) = [dst +] lhs · rhs`, single-threaded; `dst` has row stride `dst_rs` and unit
/// column stride.
///
/// # Safety
/// All pointers must be valid for `m×n`, `m×k` and `k×n` elements at their strides, and `dst`
/// must not alias the operands.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_into<T: Elem>(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut T,
    dst_rs: usize,
    accumulate: bool,
    lhs: Mat<T>,
    rhs: Mat<T>,
) {
    // SAFETY: forwarded from the caller.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            dst_rs as isize,
            accumulate,
            lhs.ptr,
            lhs.cs,
            lhs.rs,
            rhs.ptr,
            rhs.cs,
            rhs.rs,
            if accumulate { T::ONE } else { T::ZERO },
            T::ONE,
            false,
            false,
            false,
            Parallelism::None,
        )
    }
}

/// Samples per rayon task: the batch split into one contiguous chunk per thread.
fn samples_per_task(n: usize) -> usize {
    n.div_ceil(rayon::current_num_threads().max(1)).max(1)
}

/// Convolution: `y_b = W · col(x_b)`; `x` is `(n, cin, big)`, `w` is `(cout, cin·k³)`, the
/// result is `(n, cout, small)`.
pub(crate) fn conv_fwd<T: Elem>(x: &[T], w: &[T], g: &Geometry, n: usize) -> Vec<T> {
    let (rows, small, x_len) = (g.col_rows(), g.small_len(), g.cin * g.big_len());
    let y_len = g.cout * small;
    debug_assert_eq!(x.len(), n * x_len);
    debug_assert_eq!(w.len(), g.weight_len());
    let mut y = vec![T::ZERO; n * y_len];
    if y_len == 0 || x_len == 0 {
        return y;
    }
    let plane = g.small[1] * g.small[2];
    let blocks = blocks(g);
    let per = samples_per_task(n);
    y.par_chunks_mut(per * y_len).zip(x.par_chunks(per * x_len)).for_each(|(ys, xs)| {
        let mut buf = Vec::new();
        for (yb, xb) in ys.chunks_exact_mut(y_len).zip(xs.chunks_exact(x_len)) {
            for b in &blocks {
                let cols = b.planes.len() * plane;
                buf.resize(b.rows.len() * cols, T::ZERO);
                vol2col_block(xb, &mut buf, g, b);
                let lhs = Mat { ptr: w[b.rows.start..].as_ptr(), rs: rows as isize, cs: 1 };
                let rhs = Mat { ptr: buf.as_ptr(), rs: cols as isize, cs: 1 };
                let dst = yb[b.planes.start * plane..].as_mut_ptr();
                // SAFETY: W[:, rows] is cout×|rows| at row stride `rows`; buf is |rows|×cols;
                // dst is the cout×cols slab of yb at row stride `small`.
                unsafe {
                    gemm_into(g.cout, cols, b.rows.len(), dst, small, b.rows.start > 0, lhs, rhs)
                };
            }
        }
    });
    y
}

/// Adjoint of the convolution in its input (the transposed convolution):
/// `x_b = col2vol(Wᵀ · y_b)`; `dy` is `(n, cout, small)`, the result is `(n, cin, big)`.
pub(crate) fn conv_bwd_data<T: Elem>(dy: &[T], w: &[T], g: &Geometry, n: usize) -> Vec<T> {
    let (rows, small, x_len) = (g.col_rows(), g.small_len(), g.cin * g.big_len());
    let y_len = g.cout * small;
    debug_assert_eq!(dy.len(), n * y_len);
    debug_assert_eq!(w.len(), g.weight_len());
    let mut dx = vec![T::ZERO; n * x_len];
    if y_len == 0 || x_len == 0 {
        return dx;
    }
    let plane = g.small[1] * g.small[2];
    let blocks = blocks(g);
    let per = samples_per_task(n);
    dx.par_chunks_mut(per * x_len).zip(dy.par_chunks(per * y_len)).for_each(|(xs, ys)| {
        let mut buf = Vec::new();
        for (xb, yb) in xs.chunks_exact_mut(x_len).zip(ys.chunks_exact(y_len)) {
            for b in &blocks {
                let cols = b.planes.len() * plane;
                buf.resize(b.rows.len() * cols, T::ZERO);
                // Wᵀ[rows, :]: element (r, co) lives at co·rows + r.
                let lhs = Mat { ptr: w[b.rows.start..].as_ptr(), rs: 1, cs: rows as isize };
                let rhs =
                    Mat { ptr: yb[b.planes.start * plane..].as_ptr(), rs: small as isize, cs: 1 };
                // SAFETY: Wᵀ[rows, :] is |rows|×cout, the slab of yb is cout×cols at row stride
                // `small`, buf is |rows|×cols.
                unsafe {
                    gemm_into(b.rows.len(), cols, g.cout, buf.as_mut_ptr(), cols, false, lhs, rhs)
                };
                col2vol_block(&buf, xb, g, b);
            }
        }
    });
    dx
}

/// Adjoint of the convolution in its weight: `W = Σ_b dy_b · col(x_b)ᵀ`, the result is
/// `(cout, cin·k³)`. Each block's rows are accumulated over the samples of a group before the
/// next block, so that the accumulator block stays in cache.
pub(crate) fn conv_bwd_weight<T: Elem>(x: &[T], dy: &[T], g: &Geometry, n: usize) -> Vec<T> {
    let (rows, small, x_len) = (g.col_rows(), g.small_len(), g.cin * g.big_len());
    let y_len = g.cout * small;
    debug_assert_eq!(x.len(), n * x_len);
    debug_assert_eq!(dy.len(), n * y_len);
    let w_len = g.weight_len();
    if n == 0 || y_len == 0 || x_len == 0 {
        return vec![T::ZERO; w_len];
    }
    let plane = g.small[1] * g.small[2];
    let blocks = blocks(g);
    let per_group = n.div_ceil(WGRAD_GROUPS);
    let groups = n.div_ceil(per_group);
    let partials: Vec<Vec<T>> = (0..groups)
        .into_par_iter()
        .map_init(Vec::new, |buf, group| {
            let mut acc = vec![T::ZERO; w_len];
            let samples = group * per_group..((group + 1) * per_group).min(n);
            for b in &blocks {
                let cols = b.planes.len() * plane;
                buf.resize(b.rows.len() * cols, T::ZERO);
                for s in samples.clone() {
                    vol2col_block(&x[s * x_len..(s + 1) * x_len], buf, g, b);
                    let yb = &dy[s * y_len..(s + 1) * y_len];
                    let lhs = Mat {
                        ptr: yb[b.planes.start * plane..].as_ptr(),
                        rs: small as isize,
                        cs: 1,
                    };
                    // col blockᵀ: element (c, r) lives at r·cols + c.
                    let rhs = Mat { ptr: buf.as_ptr(), rs: 1, cs: cols as isize };
                    let first = s == samples.start && b.planes.start == 0;
                    let dst = acc[b.rows.start..].as_mut_ptr();
                    // SAFETY: the slab of yb is cout×cols at row stride `small`, the block
                    // transposed is cols×|rows|, dst is acc[:, rows] at row stride `rows`.
                    unsafe { gemm_into(g.cout, b.rows.len(), cols, dst, rows, !first, lhs, rhs) };
                }
            }
            acc
        })
        .collect();
    let mut parts = partials.into_iter();
    let mut total = parts.next().unwrap_or_else(|| vec![T::ZERO; w_len]);
    for part in parts {
        total.par_chunks_mut(1 << 14).zip(part.par_chunks(1 << 14)).for_each(|(t, p)| {
            for (a, &b) in t.iter_mut().zip(p) {
                *a += b;
            }
        });
    }
    total
}
