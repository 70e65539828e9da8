//! CPU kernels: the three batched convolution maps as blocked vol2col + GEMM.
//!
//! Every kernel works on contiguous NCDHW slices; `W` is the `(cout, cin·k³)` weight matrix and
//! `col(x)` the col matrix of [`col`]. The maps are
//! `conv_fwd: y = W · col(x)`, `conv_bwd_data: x = col2vol(Wᵀ · y)` and
//! `conv_bwd_weight: W = Σ_b y_b · col(x_b)ᵀ`.
//! The col matrix is produced block by block (a row range times a slab of output planes, about
//! [`BLOCK_ELEMS`] elements) into one reused scratch buffer per thread, so it stays in L2 (with
//! the `gemm` crate; OpenBLAS gets larger blocks) and is never allocated whole.
//!
//! Parallelism is over the batch: each rayon task takes a contiguous chunk of samples and runs
//! single-threaded GEMMs. Every output element is computed by one sequential code path whose
//! order depends on the shapes alone, never on the thread count; the weight gradient, the only
//! reduction over the batch, sums fixed groups of samples ([`WGRAD_GROUPS`], fixed by the batch
//! size) and adds the group partials in group order.

mod col;

use crate::geom::Geometry;
use col::{col2vol_block, vol2col_block, Block};
#[cfg(not(feature = "openblas"))]
use gemm::Parallelism;
use rayon::prelude::*;

/// Element types the kernels support (f32 and f64, the types `gemm` multiplies natively).
pub(crate) trait Elem:
    Copy + Send + Sync + Default + PartialEq + std::ops::AddAssign + 'static
{
    const ZERO: Self;
    const ONE: Self;

    /// Row-major CBLAS GEMM `c = a·b + beta·c` (the `openblas` feature).
    ///
    /// # Safety
    /// As for `cblas_?gemm`: the pointers cover their matrices at the given leading dimensions.
    #[cfg(feature = "openblas")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn cblas(
        ta: bool,
        tb: bool,
        m: usize,
        n: usize,
        k: usize,
        a: *const Self,
        lda: usize,
        b: *const Self,
        ldb: usize,
        beta: Self,
        c: *mut Self,
        ldc: usize,
    );
}

#[cfg(feature = "openblas")]
mod blas {
    // `cblas-sys` declares the CBLAS functions; the system's libopenblas provides them.
    #[link(name = "openblas")]
    unsafe extern "C" {
        /// OpenBLAS's own thread count; 1, since the kernels parallelize over the batch.
        fn openblas_set_num_threads(n: std::os::raw::c_int);
    }

    /// Makes every OpenBLAS call single-threaded (once per process): each GEMM then runs one
    /// sequential code path, as the determinism contract needs.
    pub(super) fn single_threaded() {
        static ONCE: std::sync::Once = std::sync::Once::new();
        // SAFETY: a plain setter of OpenBLAS's global thread count.
        ONCE.call_once(|| unsafe { openblas_set_num_threads(1) });
    }

    pub(super) fn trans(t: bool) -> cblas_sys::CBLAS_TRANSPOSE {
        if t {
            cblas_sys::CBLAS_TRANSPOSE::CblasTrans
        } else {
            cblas_sys::CBLAS_TRANSPOSE::CblasNoTrans
        }
    }

    pub(super) fn int(v: usize) -> std::os::raw::c_int {
        std::os::raw::c_int::try_from(v).expect("matrix dimension fits a C int")
    }
}

macro_rules! elem {
    ($t:ty, $gemm:ident) => {
        impl Elem for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;

            #[cfg(feature = "openblas")]
            unsafe fn cblas(
                ta: bool,
                tb: bool,
                m: usize,
                n: usize,
                k: usize,
                a: *const Self,
                lda: usize,
                b: *const Self,
                ldb: usize,
                beta: Self,
                c: *mut Self,
                ldc: usize,
            ) {
                use blas::{int, trans};
                blas::single_threaded();
                // SAFETY: forwarded from the caller.
                unsafe {
                    cblas_sys::$gemm(
                        cblas_sys::CBLAS_LAYOUT::CblasRowMajor,
                        trans(ta),
                        trans(tb),
                        int(m),
                        int(n),
                        int(k),
                        1.0,
                        a,
                        int(lda),
                        b,
                        int(ldb),
                        beta,
                        c,
                        int(ldc),
                    )
                }
            }
        }
    };
}

elem!(f32, cblas_sgemm);
elem!(f64, cblas_dgemm);

/// Number of groups the batch is split into for the weight gradient's reduction. It is a
/// constant so that the summation order depends on the batch size only, never on the threads.
const WGRAD_GROUPS: usize = 8;

/// Target size (elements) of one block of the col matrix.
#[cfg(not(feature = "openblas"))]
const BLOCK_ELEMS: usize = 64 * 1024;
/// OpenBLAS packs its operands itself and does better with few large calls (1 M elements: 11%
/// faster than 64 K on the 64→128 16³ layer, 4 M no better).
#[cfg(feature = "openblas")]
const BLOCK_ELEMS: usize = 1024 * 1024;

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
    #[cfg(feature = "openblas")]
    {
        // A `rows × cols` operand with unit column stride is "no transpose" at leading dimension
        // `rs`; one with unit row stride is the transpose of a row-major matrix at `cs`. With a
        // single row (or column) the unused stride is arbitrary, so the leading dimension is
        // raised to what CBLAS requires.
        let op = |x: Mat<T>, rows: usize, cols: usize| {
            if x.cs == 1 && (rows <= 1 || x.rs as usize >= cols) {
                (false, (x.rs as usize).max(cols).max(1))
            } else {
                (true, (x.cs as usize).max(rows).max(1))
            }
        };
        let ((ta, lda), (tb, ldb)) = (op(lhs, m, k), op(rhs, k, n));
        let beta = if accumulate { T::ONE } else { T::ZERO };
        let ldc = dst_rs.max(n).max(1);
        // SAFETY: forwarded from the caller; `m`, `n` or `k` zero is a no-op for CBLAS too.
        unsafe { T::cblas(ta, tb, m, n, k, lhs.ptr, lda, rhs.ptr, ldb, beta, dst, ldc) };
    }
    #[cfg(not(feature = "openblas"))]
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
        let (mut buf, mut scratch) = (Vec::new(), Vec::new());
        for (yb, xb) in ys.chunks_exact_mut(y_len).zip(xs.chunks_exact(x_len)) {
            for b in &blocks {
                let cols = b.planes.len() * plane;
                buf.resize(b.rows.len() * cols, T::ZERO);
                vol2col_block(xb, &mut buf, g, b, &mut scratch);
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
        let (mut buf, mut scratch) = (Vec::new(), Vec::new());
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
                col2vol_block(&buf, xb, g, b, &mut scratch);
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
        .map_init(
            || (Vec::new(), Vec::new()),
            |(buf, scratch), group| {
                let mut acc = vec![T::ZERO; w_len];
                let samples = group * per_group..((group + 1) * per_group).min(n);
                for b in &blocks {
                    let cols = b.planes.len() * plane;
                    buf.resize(b.rows.len() * cols, T::ZERO);
                    for s in samples.clone() {
                        vol2col_block(&x[s * x_len..(s + 1) * x_len], buf, g, b, scratch);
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
                        unsafe {
                            gemm_into(g.cout, b.rows.len(), cols, dst, rows, !first, lhs, rhs)
                        };
                    }
                }
                acc
            },
        )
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
