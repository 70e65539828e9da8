//! Minibatch discrimination (Salimans et al. 2016, "Improved techniques for training GANs"), as
//! in their reference implementation: a learned tensor T ∈ ℝ^{A×B×C}, weight-normalized over the
//! input axis A (T = θ · exp(s) / ‖θ‖ per kernel entry (b, c)), maps the features fᵢ ∈ ℝᴬ to
//! Mᵢ ∈ ℝ^{B×C}; c_b(i, j) = exp(−‖M_{i,b} − M_{j,b}‖₁); o(i)_b = Σ_{j≠i} c_b(i, j) + bias_b,
//! the bias initialized at −1; the output is [fᵢ, o(i)].
//!
//! The weight normalization is applied after the matrix product (x·θ, then scaled per column),
//! which is the same function without materializing the normalized tensor. Composed of candle
//! ops, so autograd works through it on every device.

use candle_core::{
    backend::BackendStorage, bail, CpuStorage, CustomOp1, DType, Layout, Result, Shape, Tensor,
    Var, WithDType, D,
};

use rayon::prelude::*;

use crate::cpu;

/// The layer's parameters: θ (A, B, C), the log of the weight-norm scale (B, C), the bias (B).
pub struct MinibatchDiscrimination {
    pub theta: Var,
    pub log_scale: Var,
    pub bias: Var,
}

impl MinibatchDiscrimination {
    /// (A, B, C).
    pub fn dims(&self) -> (usize, usize, usize) {
        let d = self.theta.as_tensor().dims();
        (d[0], d[1], d[2])
    }

    /// `x` (N, A) → (N, A + B). With `frozen`, the parameters take no gradient.
    pub fn forward(&self, x: &Tensor, frozen: bool) -> Result<Tensor> {
        let pick = |v: &Var| if frozen { v.as_detached_tensor() } else { v.as_tensor().clone() };
        mbd(x, &pick(&self.theta), &pick(&self.log_scale), &pick(&self.bias))
    }
}

/// The function itself, on plain tensors (for the layer and for finite-difference tests). On
/// the CPU the column norms of θ and the pairwise closeness run as fused kernels
/// ([`col_norms`], [`pair_closeness`]); elsewhere as candle ops ([`mbd_composite`]).
pub fn mbd(x: &Tensor, theta: &Tensor, log_scale: &Tensor, bias: &Tensor) -> Result<Tensor> {
    if !x.device().is_cpu() {
        return mbd_composite(x, theta, log_scale, bias);
    }
    let (a, b, c) = theta.dims3()?;
    let n = x.dim(0)?;
    let theta = theta.reshape((a, b * c))?;
    let norm = col_norms(&theta)?.reshape((1, b * c))?;
    let scale = (log_scale.exp()?.reshape((1, b * c))? / norm)?;
    let m = conv3d::matmul(x, &theta)?.broadcast_mul(&scale)?.reshape((n, b, c))?;
    let o = pair_closeness(&m)?.broadcast_add(&bias.reshape((1, b))?)?; // (N, B)
    Tensor::cat(&[x, &o], 1)
}

/// [`mbd`] composed of candle ops (any device; the oracle of the fused kernels).
pub fn mbd_composite(
    x: &Tensor,
    theta: &Tensor,
    log_scale: &Tensor,
    bias: &Tensor,
) -> Result<Tensor> {
    let (a, b, c) = theta.dims3()?;
    let n = x.dim(0)?;
    let norm = theta.sqr()?.sum_keepdim(0)?.sqrt()?.reshape((1, b * c))?;
    let scale = (log_scale.exp()?.reshape((1, b * c))? / norm)?;
    let m = x.matmul(&theta.reshape((a, b * c))?)?.broadcast_mul(&scale)?.reshape((n, b, c))?;
    let diff = m.unsqueeze(1)?.broadcast_sub(&m.unsqueeze(0)?)?; // (N, N, B, C)
    let l1 = diff.abs()?.sum(D::Minus1)?; // (N, N, B)
    let eye = Tensor::eye(n, x.dtype(), x.device())?;
    let mask = (1.0 - eye)?.reshape((n, n, 1))?;
    let close = l1.neg()?.exp()?.broadcast_mul(&mask)?;
    let o = close.sum(1)?.broadcast_add(&bias.reshape((1, b))?)?; // (N, B)
    Tensor::cat(&[x, &o], 1)
}

/// Rows of θ per partial sum of [`col_norms`]: a constant, so that the summation order does
/// not depend on the number of threads.
const NORM_CHUNK: usize = 256;

/// The Euclidean norm of every column of a matrix `(A, J)` → `(J)`, in one parallel pass
/// (candle's strided reduction over the first axis is slow at θ's 8 M entries).
pub fn col_norms(t: &Tensor) -> Result<Tensor> {
    t.contiguous()?.apply_op1(ColNorms)
}

/// Σ_{j≠i} exp(−‖M_ib − M_jb‖₁) for `M` `(N, B, C)` → `(N, B)`, without the `(N, N, B, C)`
/// intermediates of the composition.
pub fn pair_closeness(m: &Tensor) -> Result<Tensor> {
    m.contiguous()?.apply_op1(PairCloseness)
}

/// The element types of the fused kernels: candle's f32 and f64, read as f64.
trait Float: WithDType + Into<f64> {}
impl<T: WithDType + Into<f64>> Float for T {}

/// Runs `f32_fn` or `f64_fn` on the data of a CPU tensor (made contiguous), by its dtype.
fn on_cpu<R>(
    t: &Tensor,
    f32_fn: impl FnOnce(&[f32]) -> R,
    f64_fn: impl FnOnce(&[f64]) -> R,
) -> Result<R> {
    match t.dtype() {
        DType::F32 => cpu::with_slice(t, f32_fn),
        DType::F64 => cpu::with_slice(t, f64_fn),
        other => bail!("minibatch discrimination: unsupported dtype {other:?}"),
    }
}

/// The storage that `f32_fn` or `f64_fn` makes from a contiguous CPU argument, by its dtype.
fn dispatch(
    s: &CpuStorage,
    l: &Layout,
    f32_fn: impl FnOnce(&[f32]) -> Vec<f32>,
    f64_fn: impl FnOnce(&[f64]) -> Vec<f64>,
) -> Result<CpuStorage> {
    Ok(match s.dtype() {
        DType::F32 => CpuStorage::F32(f32_fn(cpu::slice(s, l)?)),
        DType::F64 => CpuStorage::F64(f64_fn(cpu::slice(s, l)?)),
        other => bail!("minibatch discrimination: unsupported dtype {other:?}"),
    })
}

struct ColNorms;

fn col_norms_of<T: Float>(t: &[T], j: usize) -> Vec<T> {
    let partials: Vec<Vec<f64>> = t
        .par_chunks(NORM_CHUNK * j.max(1))
        .map(|rows| {
            let mut acc = vec![0f64; j];
            for row in rows.chunks_exact(j.max(1)) {
                for (a, &v) in acc.iter_mut().zip(row) {
                    let v: f64 = v.into();
                    *a += v * v;
                }
            }
            acc
        })
        .collect();
    let mut total = vec![0f64; j];
    for p in &partials {
        for (t, v) in total.iter_mut().zip(p) {
            *t += v;
        }
    }
    total.into_iter().map(|v| T::from_f64(v.sqrt())).collect()
}

/// dθ[a, j] = g_j · θ[a, j] / n_j (zero for a zero column).
fn col_norms_bwd<T: Float>(t: &[T], n: &[T], g: &[T]) -> Vec<T> {
    let j = n.len().max(1);
    let k: Vec<f64> = n
        .iter()
        .zip(g)
        .map(|(&n, &g)| {
            let n: f64 = n.into();
            if n > 0.0 {
                g.into() / n
            } else {
                0.0
            }
        })
        .collect();
    let mut out: Vec<T> = t.to_vec();
    out.par_chunks_mut(NORM_CHUNK * j).for_each(|rows| {
        for row in rows.chunks_exact_mut(j) {
            for (o, &kj) in row.iter_mut().zip(&k) {
                let v: f64 = (*o).into();
                *o = T::from_f64(v * kj);
            }
        }
    });
    out
}

impl CustomOp1 for ColNorms {
    fn name(&self) -> &'static str {
        "mbd-col-norms"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let &[_, j] = l.dims() else { bail!("col_norms needs a matrix, got {:?}", l.dims()) };
        let out = dispatch(s, l, |t| col_norms_of(t, j), |t| col_norms_of(t, j))?;
        Ok((out, Shape::from(j)))
    }

    fn bwd(&self, arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (r, g) = (res.contiguous()?, grad.contiguous()?);
        let out = on_cpu(
            arg,
            |t| -> Result<Tensor> {
                let (n, gv) = (r.to_vec1::<f32>()?, g.to_vec1::<f32>()?);
                Tensor::from_vec(col_norms_bwd(t, &n, &gv), arg.shape(), arg.device())
            },
            |t| -> Result<Tensor> {
                let (n, gv) = (r.to_vec1::<f64>()?, g.to_vec1::<f64>()?);
                Tensor::from_vec(col_norms_bwd(t, &n, &gv), arg.shape(), arg.device())
            },
        )??;
        Ok(Some(out))
    }
}

struct PairCloseness;

/// e[i][j][b] = exp(−Σ_c |M_ibc − M_jbc|) for one row `i`, all `j` and `b`.
fn closeness_row<T: Float>(m: &[T], i: usize, n: usize, b: usize, c: usize, out: &mut [f64]) {
    let mi = &m[i * b * c..(i + 1) * b * c];
    for j in 0..n {
        let mj = &m[j * b * c..(j + 1) * b * c];
        for kb in 0..b {
            let l1: f64 = (0..c)
                .map(|kc| {
                    let (p, q): (f64, f64) = (mi[kb * c + kc].into(), mj[kb * c + kc].into());
                    (p - q).abs()
                })
                .sum();
            out[j * b + kb] = (-l1).exp();
        }
    }
}

fn pairs_fwd<T: Float>(m: &[T], n: usize, b: usize, c: usize) -> Vec<T> {
    let mut o = vec![T::from_f64(0.0); n * b];
    o.par_chunks_mut(b.max(1)).enumerate().for_each(|(i, oi)| {
        let mut e = vec![0f64; n * b];
        closeness_row(m, i, n, b, c, &mut e);
        for (kb, out) in oi.iter_mut().enumerate() {
            let s: f64 = (0..n).filter(|&j| j != i).map(|j| e[j * b + kb]).sum();
            *out = T::from_f64(s);
        }
    });
    o
}

/// dM_ibc = −Σ_{j≠i} (g_ib + g_jb) · e_ijb · sign(M_ibc − M_jbc): every pair enters o_ib and o_jb.
fn pairs_bwd<T: Float>(m: &[T], g: &[T], n: usize, b: usize, c: usize) -> Vec<T> {
    let mut dm = vec![T::from_f64(0.0); n * b * c];
    dm.par_chunks_mut((b * c).max(1)).enumerate().for_each(|(i, di)| {
        let mut e = vec![0f64; n * b];
        closeness_row(m, i, n, b, c, &mut e);
        let mut acc = vec![0f64; b * c];
        for j in (0..n).filter(|&j| j != i) {
            for kb in 0..b {
                let w: f64 = (g[i * b + kb].into() + g[j * b + kb].into()) * e[j * b + kb];
                for kc in 0..c {
                    let (p, q): (f64, f64) =
                        (m[(i * b + kb) * c + kc].into(), m[(j * b + kb) * c + kc].into());
                    let sign = if p > q {
                        1.0
                    } else if p < q {
                        -1.0
                    } else {
                        0.0
                    };
                    acc[kb * c + kc] -= w * sign;
                }
            }
        }
        for (d, a) in di.iter_mut().zip(acc) {
            *d = T::from_f64(a);
        }
    });
    dm
}

impl CustomOp1 for PairCloseness {
    fn name(&self) -> &'static str {
        "mbd-pair-closeness"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let &[n, b, c] = l.dims() else {
            bail!("pair_closeness needs (N, B, C), got {:?}", l.dims())
        };
        let out = dispatch(s, l, |m| pairs_fwd(m, n, b, c), |m| pairs_fwd(m, n, b, c))?;
        Ok((out, Shape::from((n, b))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (n, b, c) = arg.dims3()?;
        let g = grad.contiguous()?;
        let out = on_cpu(
            arg,
            |m| -> Result<Tensor> {
                let gv = g.flatten_all()?.to_vec1::<f32>()?;
                Tensor::from_vec(pairs_bwd(m, &gv, n, b, c), arg.shape(), arg.device())
            },
            |m| -> Result<Tensor> {
                let gv = g.flatten_all()?.to_vec1::<f64>()?;
                Tensor::from_vec(pairs_bwd(m, &gv, n, b, c), arg.shape(), arg.device())
            },
        )??;
        Ok(Some(out))
    }
}
