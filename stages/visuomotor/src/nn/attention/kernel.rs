//! The whole self-attention block as one candle op on the CPU (f32 and f64), forward and
//! backward, sample by sample.
//!
//! Composed of candle ops the block is about twenty nodes, and three of them hold (N, P, P)
//! tensors (the scores, their softmax, its gradient): P = 256 at 16×16, so 4 MB each for a
//! batch of 16, each allocated, zero-filled for candle's gradient accumulation and added to.
//! Here each sample's P × P matrix is computed, used and dropped in one task while it is in
//! cache, and the backward keeps only the softmax β of each sample from the forward.
//!
//! The arguments are x (N, C, H, W), the stacked 1×1 weights `W = [w_f; w_g; w_h]`
//! (2k + C, C) with k = C/8, and the stacked `[b_f; b_g; b_h; γ]` (2k + C + 1). Per sample,
//! with X (C, P):
//!
//! ```text
//! forward   Π = W X + b          (2k + C, P): F = Π[0..k], G = Π[k..2k], H = Π[2k..]
//!           S = Fᵀ G, β = softmax of S down each column, O = H β, Y = γ O + X
//! backward  dO = γ dY, dH = dO βᵀ, dβ = Hᵀ dO, dS = β ⊙ (dβ − 1 (1ᵀ (β ⊙ dβ)))
//!           dF = G dSᵀ, dG = F dS, dX = dY + Wᵀ dΠ,
//!           dW = Σ dΠ Xᵀ, db = Σ dΠ 1, dγ = Σ ⟨dY, O⟩   (sums over the batch)
//! ```
//!
//! The products are single-threaded GEMMs (the `gemm` crate, as candle's matmul) but for the
//! thin ones with k, which are loops here ([`scores`], [`key_grads`]); each task is one sample,
//! and the sums over the batch add the per-sample parts in sample order, so the result does not
//! depend on the thread count.

use std::sync::Mutex;

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::{column_max, softmax_columns_from_max, Real};

/// The block of one forward, which keeps what its backward needs.
pub(super) struct AttentionOp {
    saved: Mutex<Option<Saved>>,
}

impl AttentionOp {
    pub fn new() -> Self {
        Self { saved: Mutex::new(None) }
    }
}

/// Per sample: Π, β and O of the forward.
struct Buffers<T> {
    proj: Vec<T>,
    beta: Vec<T>,
    o: Vec<T>,
}

enum Saved {
    F32(Buffers<f32>),
    F64(Buffers<f64>),
}

/// The sizes of one call: batch, channels, positions, key channels.
#[derive(Clone, Copy)]
struct Dims {
    n: usize,
    c: usize,
    p: usize,
    k: usize,
}

impl Dims {
    /// Rows of Π.
    fn r(&self) -> usize {
        2 * self.k + self.c
    }
}

/// A GEMM operand: base pointer and row and column strides.
#[derive(Clone, Copy)]
struct Mat<T> {
    ptr: *const T,
    rs: usize,
    cs: usize,
}

fn row_major<T>(s: &[T], cols: usize) -> Mat<T> {
    Mat { ptr: s.as_ptr(), rs: cols, cs: 1 }
}

/// The transpose of a row-major matrix with `cols` columns.
fn transposed<T>(s: &[T], cols: usize) -> Mat<T> {
    Mat { ptr: s.as_ptr(), rs: 1, cs: cols }
}

/// `dst (m×n, row-major) = [dst +] lhs (m×k) · rhs (k×n)`, single-threaded.
fn gemm<T: Real>(
    (m, n, k): (usize, usize, usize),
    dst: &mut [T],
    accumulate: bool,
    lhs: Mat<T>,
    rhs: Mat<T>,
) {
    assert!(dst.len() >= m * n, "attention: GEMM destination too small");
    // SAFETY: every caller passes operands that are slices of at least m×k and k×n elements at
    // the given strides (checked by the slice lengths in `sample_fwd` and `sample_bwd`), and
    // `dst` is a distinct m×n row-major slice.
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
            lhs.cs as isize,
            lhs.rs as isize,
            rhs.ptr,
            rhs.cs as isize,
            rhs.rs as isize,
            if accumulate { T::ONE } else { T::ZERO },
            T::ONE,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

/// One sample's forward: fills Π, β, O and Y from X.
fn sample_fwd<T: Real>(d: Dims, w: &[T], b: &[T], x: &[T], bufs: [&mut [T]; 4]) {
    let Dims { c, p, k, .. } = d;
    let r = d.r();
    let [proj, beta, o, y] = bufs;
    gemm((r, p, c), proj, false, row_major(w, c), row_major(x, p));
    for (row, &bias) in proj.chunks_exact_mut(p).zip(b) {
        for v in row {
            *v += bias;
        }
    }
    let (f, rest) = proj.split_at(k * p);
    let (g, h) = rest.split_at(k * p);
    let max = scores(f, g, p, beta);
    softmax_columns_from_max(beta, &max);
    gemm((c, p, p), o, false, row_major(h, p), row_major(beta, p));
    let gamma = b[r];
    for ((y, &o), &x) in y.iter_mut().zip(o.iter()).zip(x) {
        *y = gamma * o + x;
    }
}

/// Scratch of one backward task: dO, dβ (then dS), dΠ, βᵀ.
type Scratch<T> = (Vec<T>, Vec<T>, Vec<T>, Vec<T>);

/// One sample's backward: dX into `dx`, and when `weights` the sample's dW (r×c), db (r) and dγ
/// as one vector `[dW, db, dγ]`.
#[allow(clippy::too_many_arguments)]
fn sample_bwd<T: Real>(
    d: Dims,
    (w, b): (&[T], &[T]),
    (x, dy): (&[T], &[T]),
    saved: (&[T], &[T], &[T]),
    dx: &mut [T],
    weights: bool,
    scratch: &mut Scratch<T>,
) -> Vec<T> {
    let Dims { c, p, k, .. } = d;
    let r = d.r();
    let (proj, beta, o) = saved;
    let (d_o, d_beta, d_proj, beta_t) = scratch;
    d_o.resize(c * p, T::ZERO);
    d_beta.resize(p * p, T::ZERO);
    d_proj.resize(r * p, T::ZERO);
    beta_t.resize(p * p, T::ZERO);
    let gamma = b[r];
    for (a, &g) in d_o.iter_mut().zip(dy) {
        *a = gamma * g;
    }
    let (f, rest) = proj.split_at(k * p);
    let (g, h) = rest.split_at(k * p);
    // dβ = Hᵀ dO, then dS in place.
    gemm((p, p, c), d_beta, false, transposed(h, p), row_major(d_o, p));
    let mut dot = vec![T::ZERO; p];
    for (br, gr) in beta.chunks_exact(p).zip(d_beta.chunks_exact(p)) {
        for ((s, &a), &b) in dot.iter_mut().zip(br).zip(gr) {
            *s += a * b;
        }
    }
    for (br, gr) in beta.chunks_exact(p).zip(d_beta.chunks_exact_mut(p)) {
        for ((g, &a), &s) in gr.iter_mut().zip(br).zip(&dot) {
            *g = a * (*g - s);
        }
    }
    let (df, rest) = d_proj.split_at_mut(k * p);
    let (dg, dh) = rest.split_at_mut(k * p);
    // dH = dO βᵀ through βᵀ made explicit: the GEMM is twice as fast with a row-major operand.
    transpose(beta, p, beta_t);
    gemm((c, p, p), dh, false, row_major(d_o, p), row_major(beta_t, p));
    key_grads((f, g), d_beta, p, (df, dg));
    dx.copy_from_slice(dy);
    gemm((c, p, r), dx, true, transposed(w, c), row_major(d_proj, p));
    if !weights {
        return Vec::new();
    }
    let mut part = vec![T::ZERO; r * c + r + 1];
    let (dw, rest) = part.split_at_mut(r * c);
    gemm((r, c, p), dw, false, row_major(d_proj, p), transposed(x, p));
    for (db, row) in rest.iter_mut().zip(d_proj.chunks_exact(p)) {
        *db = row.iter().fold(T::ZERO, |a, &v| a + v);
    }
    rest[r] = dy.iter().zip(o).fold(T::ZERO, |a, (&g, &o)| a + g * o);
    part
}

/// `S = Fᵀ G` (P × P) for F, G (k × P): row i of S is `Σ_a F[a, i] G[a, :]`; and the column
/// maxima of S for the softmax, while each row is in cache. The GEMM crate does this K = k
/// product at a third of its usual rate.
fn scores<T: Real>(f: &[T], g: &[T], p: usize, s: &mut [T]) -> Vec<T> {
    let mut max = Vec::new();
    for (i, row) in s.chunks_exact_mut(p).enumerate() {
        row.fill(T::ZERO);
        for (fa, ga) in f.chunks_exact(p).zip(g.chunks_exact(p)) {
            let w = fa[i];
            for (o, &v) in row.iter_mut().zip(ga) {
                *o += w * v;
            }
        }
        if i == 0 {
            max = row.to_vec();
        } else {
            column_max(&mut max, row);
        }
    }
    max
}

/// `dF = G dSᵀ` and `dG = F dS` for F, G (k × P) and dS (P × P), in one pass over the rows of
/// dS: `dF[a, i] = ⟨G[a, :], dS[i, :]⟩`, `dG[a, :] = Σ_i F[a, i] dS[i, :]`. With k rows these
/// are too thin for the GEMM crate (5 GFLOP/s for the first, whose dSᵀ it packs).
fn key_grads<T: Real>((f, g): (&[T], &[T]), ds: &[T], p: usize, (df, dg): (&mut [T], &mut [T])) {
    dg.fill(T::ZERO);
    for (i, row) in ds.chunks_exact(p).enumerate() {
        for a in 0..f.len() / p {
            df[a * p + i] = dot(&g[a * p..(a + 1) * p], row);
            let w = f[a * p + i];
            for (o, &v) in dg[a * p..(a + 1) * p].iter_mut().zip(row) {
                *o += w * v;
            }
        }
    }
}

/// `⟨a, b⟩` with eight partial sums (so that the loop vectorizes), added in a fixed order.
fn dot<T: Real>(a: &[T], b: &[T]) -> T {
    let mut acc = [T::ZERO; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail = ca.remainder().iter().zip(cb.remainder()).fold(T::ZERO, |s, (&x, &y)| s + x * y);
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// `out = aᵀ` for a square `p × p` row-major `a`, eight rows of `a` at a time: each output
/// row gets a run of eight from eight sequential input streams.
fn transpose<T: Real>(a: &[T], p: usize, out: &mut [T]) {
    let full = p - p % 8;
    for i0 in (0..full).step_by(8) {
        let rows: [&[T]; 8] = std::array::from_fn(|r| &a[(i0 + r) * p..(i0 + r + 1) * p]);
        for (j, dst) in out.chunks_exact_mut(p).enumerate() {
            let dst = &mut dst[i0..i0 + 8];
            for r in 0..8 {
                dst[r] = rows[r][j];
            }
        }
    }
    for i in full..p {
        for j in 0..p {
            out[j * p + i] = a[i * p + j];
        }
    }
}

fn forward<T: Real>(d: Dims, x: &[T], w: &[T], b: &[T]) -> (Vec<T>, Buffers<T>) {
    let Dims { n, c, p, .. } = d;
    let r = d.r();
    let mut y = vec![T::ZERO; n * c * p];
    let mut bufs =
        Buffers { proj: vec![T::ZERO; n * r * p], beta: vec![T::ZERO; n * p * p], o: y.clone() };
    y.par_chunks_mut(c * p)
        .zip(bufs.proj.par_chunks_mut(r * p))
        .zip(bufs.beta.par_chunks_mut(p * p))
        .zip(bufs.o.par_chunks_mut(c * p))
        .zip(x.par_chunks(c * p))
        .for_each(|((((y, proj), beta), o), x)| sample_fwd(d, w, b, x, [proj, beta, o, y]));
    (y, bufs)
}

/// dX (N, C, P) and, when `weights`, `[dW, db, dγ]` summed over the batch in sample order.
fn backward<T: Real>(
    d: Dims,
    (w, b): (&[T], &[T]),
    (x, dy): (&[T], &[T]),
    bufs: &Buffers<T>,
    weights: bool,
) -> (Vec<T>, Vec<T>) {
    let Dims { n, c, p, .. } = d;
    let r = d.r();
    let mut dx = vec![T::ZERO; n * c * p];
    let parts: Vec<Vec<T>> = dx
        .par_chunks_mut(c * p)
        .enumerate()
        .map_init(
            || (Vec::new(), Vec::new(), Vec::new(), Vec::new()),
            |scratch, (s, dx)| {
                let at = |len: usize| (s * len, (s + 1) * len);
                let (x0, x1) = at(c * p);
                let (p0, p1) = at(r * p);
                let (b0, b1) = at(p * p);
                let saved = (&bufs.proj[p0..p1], &bufs.beta[b0..b1], &bufs.o[x0..x1]);
                sample_bwd(d, (w, b), (&x[x0..x1], &dy[x0..x1]), saved, dx, weights, scratch)
            },
        )
        .collect();
    let mut total = vec![T::ZERO; if weights { r * c + r + 1 } else { 0 }];
    for part in &parts {
        for (t, &v) in total.iter_mut().zip(part) {
            *t += v;
        }
    }
    (dx, total)
}

/// (N, C, P, k) of the arguments, or why they do not fit together.
fn dims(lx: &Layout, lw: &Layout, lb: &Layout) -> Result<Dims> {
    let (n, c, h, wd) = lx.shape().dims4()?;
    let k = c / 8;
    let r = 2 * k + c;
    if lw.dims() != [r, c] || lb.dims() != [r + 1] {
        candle_core::bail!(
            "attention: weights {:?} and biases {:?} for {c} channels (expected [{r}, {c}] and [{}])",
            lw.dims(),
            lb.dims(),
            r + 1
        );
    }
    Ok(Dims { n, c, p: h * wd, k })
}

impl CustomOp3 for AttentionOp {
    fn name(&self) -> &'static str {
        "self-attention"
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
        sb: &CpuStorage,
        lb: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let d = dims(lx, lw, lb)?;
        use train::cpu::slice;
        let (y, saved) = match sx {
            CpuStorage::F32(_) => {
                let (x, w, b) = (slice(sx, lx)?, slice(sw, lw)?, slice(sb, lb)?);
                let (y, bufs) = forward::<f32>(d, x, w, b);
                (CpuStorage::F32(y), Saved::F32(bufs))
            }
            CpuStorage::F64(_) => {
                let (x, w, b) = (slice(sx, lx)?, slice(sw, lw)?, slice(sb, lb)?);
                let (y, bufs) = forward::<f64>(d, x, w, b);
                (CpuStorage::F64(y), Saved::F64(bufs))
            }
            other => candle_core::bail!("attention: unsupported dtype {:?}", other.dtype()),
        };
        *self.saved.lock().expect("attention buffers") = Some(saved);
        Ok((y, lx.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let d = {
            let layout = |t: &Tensor| Layout::contiguous(t.shape());
            dims(&layout(x), &layout(w), &layout(b))?
        };
        let weights = w.track_op() || b.track_op();
        let saved = self.saved.lock().expect("attention buffers");
        let Some(saved) = saved.as_ref() else {
            candle_core::bail!("attention: backward before forward (this is a bug in pipeline)")
        };
        use train::cpu::with_slice;
        macro_rules! run {
            ($t:ty, $bufs:expr) => {
                with_slice(x, |x: &[$t]| {
                    with_slice(w, |w: &[$t]| {
                        with_slice(b, |b: &[$t]| {
                            with_slice(grad, |dy: &[$t]| {
                                backward(d, (w, b), (x, dy), $bufs, weights)
                            })
                        })
                    })
                })????
            };
        }
        let (dx, dwb) = match saved {
            Saved::F32(bufs) => {
                let (dx, dwb) = run!(f32, bufs);
                (Tensor::from_vec(dx, x.shape(), x.device())?, dwb_tensors(dwb, d, x)?)
            }
            Saved::F64(bufs) => {
                let (dx, dwb) = run!(f64, bufs);
                (Tensor::from_vec(dx, x.shape(), x.device())?, dwb_tensors(dwb, d, x)?)
            }
        };
        let (dw, db) = match dwb {
            Some((dw, db)) => (w.track_op().then_some(dw), b.track_op().then_some(db)),
            None => (None, None),
        };
        Ok((x.track_op().then_some(dx), dw, db))
    }
}

/// `[dW, db, dγ]` as the tensors dW (r, c) and `[db, dγ]` (r + 1); none when empty.
fn dwb_tensors<T: Real>(dwb: Vec<T>, d: Dims, like: &Tensor) -> Result<Option<(Tensor, Tensor)>> {
    if dwb.is_empty() {
        return Ok(None);
    }
    let (r, c) = (d.r(), d.c);
    let dw = Tensor::from_slice(&dwb[..r * c], (r, c), like.device())?;
    let db = Tensor::from_slice(&dwb[r * c..], r + 1, like.device())?;
    Ok(Some((dw, db)))
}
