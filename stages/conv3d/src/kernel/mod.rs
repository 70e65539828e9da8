//! CPU kernels: the three batched convolution maps as blocked vol2col + GEMM.
//!
//! Every kernel works on contiguous NCDHW slices; `W` is the `(cout, cin·kd·kh·kw)` weight matrix and
//! `col(x)` the col matrix of [`col`]. The maps are
//! `conv_fwd: y = W · col(x)`, `conv_bwd_data: x = col2vol(Wᵀ · y)` and
//! `conv_bwd_weight: W = Σ_b y_b · col(x_b)ᵀ`.
//! The col matrix is produced block by block (a row range times a slab of output planes, about
//! [`BLOCK_ELEMS`] elements) into one reused scratch buffer per task, so it stays in L2 (with
//! the `gemm` crate; OpenBLAS gets larger blocks) and is never allocated whole. vol2col and
//! col2vol go through per-channel phase volumes ([`col`]), so every tap copies contiguous runs.
//!
//! Parallelism is over the batch: each rayon task takes a group of samples and runs
//! single-threaded GEMMs. Samples with small outputs (at most [`GROUP_COLS`]/2 voxels) form
//! groups whose col blocks sit side by side in one GEMM: the weight is packed once per group
//! and the GEMMs of the 4³ and 8³ layers get wide enough. Every output element is computed by
//! one sequential code path whose order depends on the shapes alone, never on the thread count;
//! the weight gradient, the only reduction over the batch, sums fixed groups of samples
//! ([`WGRAD_GROUPS`], fixed by the batch size) and adds the group partials in group order.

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

/// Samples whose small side has at most half this many voxels share their GEMMs: their col
/// blocks sit side by side, so that the weight is packed once for the group and the GEMMs are
/// wide enough (the 4³ layers have 64 columns per sample).
const GROUP_COLS: usize = 1024;

/// How the col matrix is cut: samples per GEMM group and the blocks of one sample.
struct Plan {
    group: usize,
    blocks: Vec<Block>,
}

/// The plan for a geometry: it depends on the shapes alone, so results do not depend on the
/// thread count. Blocks are slabs of whole output planes; a plane of more than [`BLOCK_COLS`]
/// voxels (the 64×64 frames of the video models) is cut into slabs of whole lines instead.
fn plan(g: &Geometry) -> Plan {
    let [nplanes, nlines, ow] = g.small;
    let plane = (nlines * ow).max(1);
    let small = g.small_len().max(1);
    let group = if 2 * small <= GROUP_COLS { GROUP_COLS / small } else { 1 };
    let nrows = g.col_rows();
    // Column slabs: (planes, lines) ranges with contiguous columns.
    let mut slabs = Vec::new();
    if group == 1 && plane > BLOCK_COLS && nlines > 1 {
        let sl = (BLOCK_COLS / ow.max(1)).max(1).min(nlines);
        for p in 0..nplanes {
            for l0 in (0..nlines).step_by(sl) {
                slabs.push((p..p + 1, l0..(l0 + sl).min(nlines)));
            }
        }
    } else {
        let sp = if group > 1 {
            nplanes.max(1)
        } else {
            (BLOCK_COLS / plane).max(1).min(nplanes.max(1))
        };
        for p0 in (0..nplanes).step_by(sp) {
            slabs.push((p0..(p0 + sp).min(nplanes), 0..nlines));
        }
    }
    let mut blocks = Vec::new();
    for (planes, lines) in slabs {
        let cols = (planes.len() * lines.len() * ow).max(1);
        let sr = (BLOCK_ELEMS / (group * cols)).max(16).min(nrows.max(1));
        for r0 in (0..nrows).step_by(sr) {
            let rows = r0..(r0 + sr).min(nrows);
            blocks.push(Block::new(g, rows, planes.clone(), lines.clone()));
        }
    }
    Plan { group, blocks }
}

/// Copies the `cols` columns from column `p0` of every sample in `ys` (each `(cout, small)`)
/// side by side into `out` (`cout × ys.len()/y_len·cols`).
fn gather<T: Elem>(ys: &[T], y_len: usize, g: &Geometry, p0: usize, cols: usize, out: &mut Vec<T>) {
    let (small, samples) = (g.small_len(), ys.len() / y_len);
    let ld = samples * cols;
    out.resize(g.cout * ld, T::ZERO);
    for (j, yb) in ys.chunks_exact(y_len).enumerate() {
        for co in 0..g.cout {
            let src = &yb[co * small + p0..co * small + p0 + cols];
            out[co * ld + j * cols..co * ld + (j + 1) * cols].copy_from_slice(src);
        }
    }
}

/// The `cols` columns from column `p0` of every sample in `ys` (each `(cout, small)`),
/// transposed: `out` is `(ys.len()/y_len·cols) × cout`, row-major, the channels of one column
/// contiguous.
fn gather_transposed<T: Elem>(
    ys: &[T],
    y_len: usize,
    g: &Geometry,
    p0: usize,
    cols: usize,
    out: &mut Vec<T>,
) {
    let (small, cout) = (g.small_len(), g.cout);
    out.resize(ys.len() / y_len * cols * cout, T::ZERO);
    for (j, yb) in ys.chunks_exact(y_len).enumerate() {
        let dst = &mut out[j * cols * cout..(j + 1) * cols * cout];
        for co in 0..cout {
            let src = &yb[co * small + p0..co * small + p0 + cols];
            for (c, &v) in src.iter().enumerate() {
                dst[c * cout + co] = v;
            }
        }
    }
}

/// The inverse of [`gather`]: scatters `buf` (`cout × samples·cols`) into the samples of `ys`.
fn scatter<T: Elem>(buf: &[T], ys: &mut [T], y_len: usize, g: &Geometry, p0: usize, cols: usize) {
    let (small, samples) = (g.small_len(), ys.len() / y_len);
    let ld = samples * cols;
    for (j, yb) in ys.chunks_exact_mut(y_len).enumerate() {
        for co in 0..g.cout {
            let dst = &mut yb[co * small + p0..co * small + p0 + cols];
            dst.copy_from_slice(&buf[co * ld + j * cols..co * ld + (j + 1) * cols]);
        }
    }
}

/// A matrix operand: base pointer with row and column strides (in elements).
#[derive(Clone, Copy)]
pub(crate) struct Mat<T> {
    pub ptr: *const T,
    pub rs: isize,
    pub cs: isize,
}

/// `dst (m×n) = [dst +] lhs · rhs`, single-threaded; `dst` has row stride `dst_rs` and unit
/// column stride.
///
/// # Safety
/// All pointers must be valid for `m×n`, `m×k` and `k×n` elements at their strides, and `dst`
/// must not alias the operands.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn gemm_into<T: Elem>(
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

/// Per-task scratch: the col block, the phase volumes, a gathered output block.
type Scratch<T> = (Vec<T>, Vec<T>, Vec<T>);

fn scratch<T>() -> Scratch<T> {
    (Vec::new(), Vec::new(), Vec::new())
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
    let Plan { group, blocks } = plan(g);
    y.par_chunks_mut(group * y_len).zip(x.par_chunks(group * x_len)).for_each_init(
        scratch,
        |(buf, phases, out), (ys, xs)| {
            let samples = xs.len() / x_len;
            for b in &blocks {
                let cols = b.cols(g);
                let ld = samples * cols;
                buf.resize(b.rows.len() * ld, T::ZERO);
                for (j, xb) in xs.chunks_exact(x_len).enumerate() {
                    vol2col_block(xb, &mut buf[j * cols..], ld, g, b, phases);
                }
                let lhs = Mat { ptr: w[b.rows.start..].as_ptr(), rs: rows as isize, cs: 1 };
                let rhs = Mat { ptr: buf.as_ptr(), rs: ld as isize, cs: 1 };
                let first = b.rows.start == 0;
                let p0 = b.col_start(g);
                if samples == 1 {
                    let dst = ys[p0..].as_mut_ptr();
                    // SAFETY: W[:, rows] is cout×|rows| at row stride `rows`; buf is |rows|×cols;
                    // dst is the cout×cols slab of ys at row stride `small`.
                    unsafe { gemm_into(g.cout, cols, b.rows.len(), dst, small, !first, lhs, rhs) };
                } else {
                    out.resize(g.cout * ld, T::ZERO);
                    // SAFETY: as above, with `out` the cout×ld block of the whole group.
                    unsafe {
                        gemm_into(g.cout, ld, b.rows.len(), out.as_mut_ptr(), ld, !first, lhs, rhs)
                    };
                    if b.rows.end == rows {
                        scatter(out, ys, y_len, g, p0, cols);
                    }
                }
            }
        },
    );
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
    let Plan { group, blocks } = plan(g);
    dx.par_chunks_mut(group * x_len).zip(dy.par_chunks(group * y_len)).for_each_init(
        scratch,
        |(buf, phases, gathered), (xs, ys)| {
            let samples = ys.len() / y_len;
            for b in &blocks {
                let cols = b.cols(g);
                let ld = samples * cols;
                let p0 = b.col_start(g);
                buf.resize(b.rows.len() * ld, T::ZERO);
                // Wᵀ[rows, :]: element (r, co) lives at co·rows + r.
                let lhs = Mat { ptr: w[b.rows.start..].as_ptr(), rs: 1, cs: rows as isize };
                let rhs = if samples == 1 {
                    Mat { ptr: ys[p0..].as_ptr(), rs: small as isize, cs: 1 }
                } else {
                    if b.rows.start == 0 {
                        gather(ys, y_len, g, p0, cols, gathered);
                    }
                    Mat { ptr: gathered.as_ptr(), rs: ld as isize, cs: 1 }
                };
                // SAFETY: Wᵀ[rows, :] is |rows|×cout; rhs is cout×ld (the slab of one sample at
                // row stride `small`, or the gathered group); buf is |rows|×ld.
                unsafe {
                    gemm_into(b.rows.len(), ld, g.cout, buf.as_mut_ptr(), ld, false, lhs, rhs)
                };
                for (j, xb) in xs.chunks_exact_mut(x_len).enumerate() {
                    col2vol_block(&buf[j * cols..], ld, xb, g, b, phases);
                }
            }
        },
    );
    dx
}

/// Adjoint of the convolution in its weight: `W = Σ_b dy_b · col(x_b)ᵀ`, the result is
/// `(cout, cin·k³)`. Each block's rows are accumulated over the samples of a reduction group
/// before the next block, so that the accumulator block stays in cache. The GEMMs compute the
/// transpose, `Wᵀ[rows, :] += col block · dyᵀ`, with dyᵀ transposed into a buffer once per
/// slab of columns and group of samples (channels contiguous): the `gemm` crate then packs
/// neither operand for every block, where `W[:, rows] += dy · col blockᵀ` made it pack the
/// whole col block (`|rows| × cols`) each time, more work than the multiplication itself for
/// the narrow layers (16 or 32 output channels). The sum is transposed back once at the end.
pub(crate) fn conv_bwd_weight<T: Elem>(x: &[T], dy: &[T], g: &Geometry, n: usize) -> Vec<T> {
    let (rows, small, x_len) = (g.col_rows(), g.small_len(), g.cin * g.big_len());
    let y_len = g.cout * small;
    debug_assert_eq!(x.len(), n * x_len);
    debug_assert_eq!(dy.len(), n * y_len);
    let w_len = g.weight_len();
    if n == 0 || y_len == 0 || x_len == 0 {
        return vec![T::ZERO; w_len];
    }
    let Plan { group, blocks } = plan(g);
    let per_group = n.div_ceil(WGRAD_GROUPS).max(group);
    let groups = n.div_ceil(per_group);
    let partials: Vec<Vec<T>> = (0..groups)
        .into_par_iter()
        .map_init(scratch, |(buf, phases, gathered), gi| {
            let mut acc = vec![T::ZERO; w_len];
            let samples = gi * per_group..((gi + 1) * per_group).min(n);
            // The (first column, first sample) whose dyᵀ `gathered` holds.
            let mut held = None;
            for b in &blocks {
                let cols = b.cols(g);
                let p0 = b.col_start(g);
                for s0 in samples.clone().step_by(group) {
                    let sub = s0..(s0 + group).min(samples.end);
                    let ld = sub.len() * cols;
                    buf.resize(b.rows.len() * ld, T::ZERO);
                    for (j, s) in sub.clone().enumerate() {
                        let xb = &x[s * x_len..(s + 1) * x_len];
                        vol2col_block(xb, &mut buf[j * cols..], ld, g, b, phases);
                    }
                    if held != Some((p0, s0)) {
                        let ys = &dy[sub.start * y_len..sub.end * y_len];
                        gather_transposed(ys, y_len, g, p0, cols, gathered);
                        held = Some((p0, s0));
                    }
                    // dyᵀ (ld × cout), row-major.
                    let rhs = Mat { ptr: gathered.as_ptr(), rs: g.cout as isize, cs: 1 };
                    let lhs = Mat { ptr: buf.as_ptr(), rs: ld as isize, cs: 1 };
                    let first = s0 == samples.start && p0 == 0;
                    let dst = acc[b.rows.start * g.cout..].as_mut_ptr();
                    // SAFETY: the block is |rows|×ld, dyᵀ is ld×cout, dst is Wᵀ[rows, :] at row
                    // stride `cout`.
                    unsafe { gemm_into(b.rows.len(), g.cout, ld, dst, g.cout, !first, lhs, rhs) };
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
    // Wᵀ (rows × cout) back to W (cout × rows).
    let mut w = vec![T::ZERO; w_len];
    w.par_chunks_mut(rows.max(1)).enumerate().for_each(|(co, out)| {
        for (r, o) in out.iter_mut().enumerate() {
            *o = total[r * g.cout + co];
        }
    });
    w
}

/// Tasks of [`matmul`]: the output is cut into about this many chunks of whole rows (or
/// columns), at least [`MATMUL_MIN_CHUNK`] wide; the cut depends on the shapes alone.
const MATMUL_TASKS: usize = 16;
const MATMUL_MIN_CHUNK: usize = 64;

/// `c (m×n) = a (m×k) · b (k×n)` for operands with arbitrary strides, cut along the larger of
/// `m` and `n` into chunks that rayon computes in parallel, each with one single-threaded GEMM
/// over the whole `k` (so every element has one code path, whatever the thread count).
pub(crate) fn matmul<T: Elem>(m: usize, n: usize, k: usize, a: Mat<T>, b: Mat<T>) -> Vec<T> {
    let mut c = vec![T::ZERO; m * n];
    if m == 0 || n == 0 {
        return c;
    }
    let rows = m >= n;
    let len = if rows { m } else { n };
    let chunk = len.div_ceil(MATMUL_TASKS).max(MATMUL_MIN_CHUNK);
    // Raw pointers are not Send; the tasks read the shared operands and write disjoint parts
    // of `c`.
    let (ap, bp, cp) = (a.ptr as usize, b.ptr as usize, c.as_mut_ptr() as usize);
    (0..len.div_ceil(chunk)).into_par_iter().for_each(|i| {
        let (s0, w) = (i * chunk, chunk.min(len - i * chunk));
        let (a, b) = (Mat { ptr: ap as *const T, ..a }, Mat { ptr: bp as *const T, ..b });
        // SAFETY: the chunk is rows s0..s0+w (or columns) of `c`, disjoint between tasks and
        // inside `c` (row stride n); the operand offsets stay inside `a` and `b`, for which the
        // caller vouches.
        unsafe {
            if rows {
                let lhs = Mat { ptr: a.ptr.wrapping_offset(s0 as isize * a.rs), ..a };
                gemm_into(w, n, k, (cp as *mut T).add(s0 * n), n, false, lhs, b);
            } else {
                let rhs = Mat { ptr: b.ptr.wrapping_offset(s0 as isize * b.cs), ..b };
                gemm_into(m, w, k, (cp as *mut T).add(s0), n, false, a, rhs);
            }
        }
    });
    c
}
