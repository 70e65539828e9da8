//! CPU kernels: vol2col / col2vol and the three GEMM-based batched convolution kernels.
//!
//! Every kernel works on contiguous NCDHW slices. The "col" matrix of one sample has
//! `cin * k³` rows (ordered `ci, kd, kh, kw`, the weight's own order) and one column per voxel
//! of the small side, so that `conv = W · col` with `W` the `(cout, cin·k³)` weight matrix.
//!
//! Parallelism is over the batch, each thread running a single-threaded GEMM on its own
//! contiguous chunk of samples with one reused scratch buffer. Every output element is computed
//! by exactly one sequential code path whose order does not depend on the thread count; the
//! weight gradient, the only reduction over the batch, sums fixed groups of samples (fixed by the
//! batch size alone) and then adds the group partials in group order.

use crate::geom::Geometry;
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

/// The range of output positions `o` along one axis for which `o * stride + offset` lies in
/// `[0, len)`, where `offset = kernel_tap - padding` may be negative.
fn valid_range(out_len: usize, len: usize, stride: usize, offset: isize) -> (usize, usize) {
    // smallest o with o*stride + offset >= 0
    let lo = if offset >= 0 { 0 } else { ((-offset) as usize).div_ceil(stride) };
    // largest o with o*stride + offset <= len - 1, plus one
    let hi = if (len as isize) - 1 - offset < 0 {
        0
    } else {
        (((len as isize) - 1 - offset) as usize) / stride + 1
    };
    let hi = hi.min(out_len);
    (lo.min(hi), hi)
}

/// Writes the col matrix of one sample: `col[(ci,kd,kh,kw), (od,oh,ow)] = x[ci, od·s+kd−p, …]`,
/// zero where the tap falls into the padding.
pub(crate) fn vol2col<T: Elem>(x: &[T], col: &mut [T], g: &Geometry) {
    let [d, h, w] = g.big;
    let [od_n, oh_n, ow_n] = g.small;
    let (k, s, p) = (g.k, g.stride, g.padding as isize);
    let plane = oh_n * ow_n;
    let small_len = g.small_len();
    debug_assert_eq!(x.len(), g.cin * g.big_len());
    debug_assert_eq!(col.len(), g.col_rows() * small_len);
    for (row, out) in col.chunks_exact_mut(small_len).enumerate() {
        let kw = row % k;
        let kh = (row / k) % k;
        let kd = (row / (k * k)) % k;
        let ci = row / (k * k * k);
        let xc = &x[ci * d * h * w..(ci + 1) * d * h * w];
        let (d_lo, d_hi) = valid_range(od_n, d, s, kd as isize - p);
        let (h_lo, h_hi) = valid_range(oh_n, h, s, kh as isize - p);
        let (w_lo, w_hi) = valid_range(ow_n, w, s, kw as isize - p);
        out[..d_lo * plane].fill(T::ZERO);
        out[d_hi * plane..].fill(T::ZERO);
        for od in d_lo..d_hi {
            let id = (od * s) as isize + kd as isize - p;
            let oplane = &mut out[od * plane..(od + 1) * plane];
            oplane[..h_lo * ow_n].fill(T::ZERO);
            oplane[h_hi * ow_n..].fill(T::ZERO);
            for oh in h_lo..h_hi {
                let ih = (oh * s) as isize + kh as isize - p;
                let orow = &mut oplane[oh * ow_n..(oh + 1) * ow_n];
                let base = (id as usize * h + ih as usize) * w;
                orow[..w_lo].fill(T::ZERO);
                orow[w_hi..].fill(T::ZERO);
                let iw0 = (w_lo * s) as isize + kw as isize - p;
                let xrow = &xc[base + iw0 as usize..];
                if s == 1 {
                    orow[w_lo..w_hi].copy_from_slice(&xrow[..w_hi - w_lo]);
                } else {
                    for (j, o) in orow[w_lo..w_hi].iter_mut().enumerate() {
                        *o = xrow[j * s];
                    }
                }
            }
        }
    }
}

/// The adjoint of [`vol2col`]: adds every col entry into the voxel it was read from.
/// `x` is overwritten (zeroed first).
pub(crate) fn col2vol<T: Elem>(col: &[T], x: &mut [T], g: &Geometry) {
    let [d, h, w] = g.big;
    let [od_n, oh_n, ow_n] = g.small;
    let (k, s, p) = (g.k, g.stride, g.padding as isize);
    let plane = oh_n * ow_n;
    let small_len = g.small_len();
    debug_assert_eq!(x.len(), g.cin * g.big_len());
    debug_assert_eq!(col.len(), g.col_rows() * small_len);
    x.fill(T::ZERO);
    for (row, src) in col.chunks_exact(small_len).enumerate() {
        let kw = row % k;
        let kh = (row / k) % k;
        let kd = (row / (k * k)) % k;
        let ci = row / (k * k * k);
        let xc = &mut x[ci * d * h * w..(ci + 1) * d * h * w];
        let (d_lo, d_hi) = valid_range(od_n, d, s, kd as isize - p);
        let (h_lo, h_hi) = valid_range(oh_n, h, s, kh as isize - p);
        let (w_lo, w_hi) = valid_range(ow_n, w, s, kw as isize - p);
        for od in d_lo..d_hi {
            let id = (od * s) as isize + kd as isize - p;
            for oh in h_lo..h_hi {
                let ih = (oh * s) as isize + kh as isize - p;
                let srow = &src[od * plane + oh * ow_n..od * plane + (oh + 1) * ow_n];
                let base = (id as usize * h + ih as usize) * w;
                let iw0 = (w_lo * s) as isize + kw as isize - p;
                let xrow = &mut xc[base + iw0 as usize..];
                if s == 1 {
                    for (o, &v) in xrow[..w_hi - w_lo].iter_mut().zip(&srow[w_lo..w_hi]) {
                        *o += v;
                    }
                } else {
                    for (j, &v) in srow[w_lo..w_hi].iter().enumerate() {
                        xrow[j * s] += v;
                    }
                }
            }
        }
    }
}

/// A matrix operand: base pointer with row and column strides (in elements).
#[derive(Clone, Copy)]
struct Mat<T> {
    ptr: *const T,
    rs: isize,
    cs: isize,
}

/// `dst (m×n, row-major, contiguous) = [dst +] lhs · rhs`, single-threaded.
///
/// # Safety
/// `dst` must hold `m*n` elements and the operands must be valid for their strides.
unsafe fn gemm_rowmajor<T: Elem>(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [T],
    accumulate: bool,
    lhs: Mat<T>,
    rhs: Mat<T>,
) {
    debug_assert_eq!(dst.len(), m * n);
    // SAFETY: forwarded from the caller; dst has m*n elements in row-major order.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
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

/// Splits `n` samples into at most `rayon::current_num_threads()` contiguous chunks.
fn samples_per_chunk(n: usize) -> usize {
    let threads = rayon::current_num_threads().max(1);
    n.div_ceil(threads).max(1)
}

/// Convolution: `y[b] = W · vol2col(x[b])`, `x` is `(n, cin, big)`, `w` is `(cout, cin·k³)`,
/// the result is `(n, cout, small)`.
pub(crate) fn conv_fwd<T: Elem>(x: &[T], w: &[T], g: &Geometry, n: usize) -> Vec<T> {
    let (rows, small, big) = (g.col_rows(), g.small_len(), g.big_len());
    debug_assert_eq!(x.len(), n * g.cin * big);
    debug_assert_eq!(w.len(), g.weight_len());
    let mut y = vec![T::ZERO; n * g.cout * small];
    let per = samples_per_chunk(n);
    let y_sample = g.cout * small;
    if y_sample == 0 {
        return y;
    }
    y.par_chunks_mut(per * y_sample).enumerate().for_each(|(chunk, ys)| {
        let mut col = vec![T::ZERO; rows * small];
        for (i, yb) in ys.chunks_exact_mut(y_sample).enumerate() {
            let b = chunk * per + i;
            vol2col(&x[b * g.cin * big..(b + 1) * g.cin * big], &mut col, g);
            let lhs = Mat { ptr: w.as_ptr(), rs: rows as isize, cs: 1 };
            let rhs = Mat { ptr: col.as_ptr(), rs: small as isize, cs: 1 };
            // SAFETY: w is cout×rows, col is rows×small, yb is cout×small, all row-major.
            unsafe { gemm_rowmajor(g.cout, small, rows, yb, false, lhs, rhs) };
        }
    });
    y
}

/// Adjoint of the convolution in its input: `dx[b] = col2vol(Wᵀ · dy[b])`, `dy` is
/// `(n, cout, small)`, the result is `(n, cin, big)`. This is also the transposed convolution.
pub(crate) fn conv_bwd_data<T: Elem>(dy: &[T], w: &[T], g: &Geometry, n: usize) -> Vec<T> {
    let (rows, small, big) = (g.col_rows(), g.small_len(), g.big_len());
    debug_assert_eq!(dy.len(), n * g.cout * small);
    debug_assert_eq!(w.len(), g.weight_len());
    let mut dx = vec![T::ZERO; n * g.cin * big];
    let per = samples_per_chunk(n);
    let x_sample = g.cin * big;
    if x_sample == 0 {
        return dx;
    }
    dx.par_chunks_mut(per * x_sample).enumerate().for_each(|(chunk, xs)| {
        let mut col = vec![T::ZERO; rows * small];
        for (i, xb) in xs.chunks_exact_mut(x_sample).enumerate() {
            let b = chunk * per + i;
            let dyb = &dy[b * g.cout * small..(b + 1) * g.cout * small];
            // Wᵀ: element (r, co) lives at co·rows + r.
            let lhs = Mat { ptr: w.as_ptr(), rs: 1, cs: rows as isize };
            let rhs = Mat { ptr: dyb.as_ptr(), rs: small as isize, cs: 1 };
            // SAFETY: Wᵀ is rows×cout, dyb is cout×small, col is rows×small.
            unsafe { gemm_rowmajor(rows, small, g.cout, &mut col, false, lhs, rhs) };
            col2vol(&col, xb, g);
        }
    });
    dx
}

/// Adjoint of the convolution in its weight: `dW = Σ_b dy[b] · vol2col(x[b])ᵀ`, the result is
/// `(cout, cin·k³)`. The batch is summed in [`WGRAD_GROUPS`] fixed groups, then group by group.
pub(crate) fn conv_bwd_weight<T: Elem>(x: &[T], dy: &[T], g: &Geometry, n: usize) -> Vec<T> {
    let (rows, small, big) = (g.col_rows(), g.small_len(), g.big_len());
    debug_assert_eq!(x.len(), n * g.cin * big);
    debug_assert_eq!(dy.len(), n * g.cout * small);
    let wlen = g.weight_len();
    if n == 0 {
        return vec![T::ZERO; wlen];
    }
    let per_group = n.div_ceil(WGRAD_GROUPS);
    let groups = n.div_ceil(per_group);
    let partials: Vec<Vec<T>> = (0..groups)
        .into_par_iter()
        .map_init(
            || vec![T::ZERO; rows * small],
            |col, group| {
                let mut acc = vec![T::ZERO; wlen];
                let start = group * per_group;
                let end = (start + per_group).min(n);
                for b in start..end {
                    vol2col(&x[b * g.cin * big..(b + 1) * g.cin * big], col, g);
                    let dyb = &dy[b * g.cout * small..(b + 1) * g.cout * small];
                    let lhs = Mat { ptr: dyb.as_ptr(), rs: small as isize, cs: 1 };
                    // colᵀ: element (p, r) lives at r·small + p.
                    let rhs = Mat { ptr: col.as_ptr(), rs: 1, cs: small as isize };
                    // SAFETY: dyb is cout×small, colᵀ is small×rows, acc is cout×rows.
                    unsafe { gemm_rowmajor(g.cout, rows, small, &mut acc, b > start, lhs, rhs) };
                }
                acc
            },
        )
        .collect();
    let mut parts = partials.into_iter();
    let mut total = parts.next().unwrap_or_else(|| vec![T::ZERO; wlen]);
    for part in parts {
        total.par_chunks_mut(4096).zip(part.par_chunks(4096)).for_each(|(t, p)| {
            for (a, &b) in t.iter_mut().zip(p) {
                *a += b;
            }
        });
    }
    total
}
