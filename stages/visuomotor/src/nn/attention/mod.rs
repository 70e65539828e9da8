//! The self-attention block of SAGAN (Zhang et al., 2019), placed at 16×16 in the `sagan`
//! variant's generator and discriminator (`specs/visuomotor.md`).
//!
//! For a feature map x (N, C, H, W) seen as P = H·W positions x_i ∈ ℝᶜ, with 1×1 convolutions
//! f, g (C → C/8) and h (C → C):
//!
//! ```text
//! s_ij  = f(x_i)ᵀ g(x_j)
//! β_ji  = exp(s_ij) / Σ_i exp(s_ij)        (softmax over the attended positions i)
//! o_j   = Σ_i β_ji h(x_i)
//! y_j   = γ·o_j + x_j                      (γ learned, from 0)
//! ```
//!
//! The weights can be given from outside ([`SelfAttention::forward_with`]), so that the model
//! spectrally normalizes them. On the CPU the block is one op ([`kernel`]); elsewhere it is
//! composed of candle ops ([`attend_composed`], also the oracle of the tests).

mod kernel;

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, DType, Layout, Result, Shape, Tensor, Var, WithDType};
use rayon::prelude::*;
use train::batchnorm::Activation;
use train::bias_act::bias_act;
use train::Init;

/// The block's variables.
pub struct SelfAttention {
    pub channels: usize,
    /// (C/8, C), (C/8, C), (C, C) and their biases.
    pub w_f: Var,
    pub b_f: Var,
    pub w_g: Var,
    pub b_g: Var,
    pub w_h: Var,
    pub b_h: Var,
    /// (1), starts at 0: the block begins as the identity.
    pub gamma: Var,
}

impl SelfAttention {
    /// A block over `channels` channels (at least 8), its variables named `<name>.*`, weights
    /// from N(0, 0.02²) (the DCGAN convention of the models).
    pub fn new(init: &mut Init, name: &str, channels: usize) -> Result<Self> {
        if channels < 8 {
            candle_core::bail!("self-attention needs at least 8 channels, not {channels}");
        }
        let key = channels / 8;
        let mut w = |part: &str, rows: usize| {
            init.normal(&format!("{name}.{part}"), &[rows, channels], 0.0, 0.02)
        };
        let (w_f, w_g, w_h) = (w("w_f", key)?, w("w_g", key)?, w("w_h", channels)?);
        Ok(Self {
            channels,
            w_f,
            w_g,
            w_h,
            b_f: init.constant(&format!("{name}.b_f"), &[key], 0.0)?,
            b_g: init.constant(&format!("{name}.b_g"), &[key], 0.0)?,
            b_h: init.constant(&format!("{name}.b_h"), &[channels], 0.0)?,
            gamma: init.constant(&format!("{name}.gamma"), &[1], 0.0)?,
        })
    }

    /// The block with its own weights.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_frozen(x, false)
    }

    /// The block with its own weights; with `frozen` they take no gradient (gradients still
    /// flow to `x`).
    pub fn forward_frozen(&self, x: &Tensor, frozen: bool) -> Result<Tensor> {
        let t = |v: &Var| if frozen { v.as_detached_tensor() } else { v.as_tensor().clone() };
        let weights = [t(&self.w_f), t(&self.w_g), t(&self.w_h)];
        let rest = [t(&self.b_f), t(&self.b_g), t(&self.b_h), t(&self.gamma)];
        attend(x, &weights, &rest)
    }

    /// The block with the given f, g and h weights (e.g. spectrally normalized ones).
    pub fn forward_with(
        &self,
        x: &Tensor,
        w_f: &Tensor,
        w_g: &Tensor,
        w_h: &Tensor,
    ) -> Result<Tensor> {
        let weights = [w_f.clone(), w_g.clone(), w_h.clone()];
        let rest = [&self.b_f, &self.b_g, &self.b_h, &self.gamma].map(|v| v.as_tensor().clone());
        attend(x, &weights, &rest)
    }

    pub fn vars(&self) -> Vec<&Var> {
        vec![&self.w_f, &self.b_f, &self.w_g, &self.b_g, &self.w_h, &self.b_h, &self.gamma]
    }
}

/// The block's equations (module docs) with weights `[w_f, w_g, w_h]` and
/// `[b_f, b_g, b_h, γ]`: one op on the CPU in f32 and f64 (the weights and the biases with γ
/// stacked, so that it has three arguments), the composition elsewhere.
fn attend(x: &Tensor, weights: &[Tensor; 3], rest: &[Tensor; 4]) -> Result<Tensor> {
    if !x.device().is_cpu() || !matches!(x.dtype(), DType::F32 | DType::F64) || x.rank() != 4 {
        return attend_composed(x, weights, rest);
    }
    let w = Tensor::cat(weights, 0)?;
    let b = Tensor::cat(rest, 0)?;
    x.contiguous()?.apply_op3(&w.contiguous()?, &b, kernel::AttentionOp::new())
}

/// The block composed of candle ops (any device and dtype).
pub fn attend_composed(
    x: &Tensor,
    [w_f, w_g, w_h]: &[Tensor; 3],
    [b_f, b_g, b_h, gamma]: &[Tensor; 4],
) -> Result<Tensor> {
    let (n, c, h, w) = x.dims4()?;
    let flat = x.reshape((n, c, h * w))?;
    let conv = |weight: &Tensor, bias: &Tensor| -> Result<Tensor> {
        bias_act(&weight.broadcast_matmul(&flat)?, bias, Activation::Identity)
    };
    let (f, g, hv) = (conv(w_f, b_f)?, conv(w_g, b_g)?, conv(w_h, b_h)?);
    // s[n, i, j] = f_i · g_j; softmax over i for each j.
    let s = f.transpose(1, 2)?.contiguous()?.matmul(&g)?;
    let beta = softmax_columns(&s)?;
    let o = hv.matmul(&beta)?; // o[n, :, j] = Σ_i h[n, :, i] β[n, i, j]
    (o.broadcast_mul(gamma)? + flat)?.reshape((n, c, h, w))
}

/// Softmax along axis −2 (down the columns of each matrix of the last two axes), as one op with
/// its own backward on the CPU (f32 and f64): forward, per matrix, the column maxima, the
/// exponentials and their column sums, then the scaling by their reciprocals; backward
/// `dx = y ⊙ (dy − Σ_i dy ⊙ y)` with the sums down the columns. Each pass runs along the rows,
/// so the inner loops are contiguous. candle's softmax along that axis is five ops whose backward
/// runs a dozen more with strided reductions; the matrices here are independent and each is
/// computed in one fixed order, so the result does not depend on the thread count. Other
/// devices use candle's composition.
pub fn softmax_columns(x: &Tensor) -> Result<Tensor> {
    if !x.device().is_cpu() || !matches!(x.dtype(), DType::F32 | DType::F64) || x.rank() < 2 {
        return candle_nn::ops::softmax(x, candle_core::D::Minus2);
    }
    x.contiguous()?.apply_op1(SoftmaxColumns)
}

struct SoftmaxColumns;

/// What the softmax and the attention kernel need of f32 and f64.
trait Real: WithDType {
    const ZERO: Self;
    const ONE: Self;
    fn exp(self) -> Self;
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    fn exp(self) -> Self {
        crate::nn::math::exp_f32(self)
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    fn exp(self) -> Self {
        f64::exp(self)
    }
}

/// (rows, columns) of the matrices of the last two axes.
fn matrix(dims: &[usize]) -> (usize, usize) {
    let k = dims.len();
    (dims[k - 2].max(1), dims[k - 1].max(1))
}

fn softmax_fwd<T: Real>(x: &[T], (rows, cols): (usize, usize)) -> Vec<T> {
    let mut y = x.to_vec();
    y.par_chunks_mut(rows * cols).for_each(|y| softmax_columns_in_place(y, rows, cols));
    y
}

/// The softmax down the columns of one row-major `rows × cols` matrix, in place: the column
/// maxima, then [`softmax_columns_from_max`].
fn softmax_columns_in_place<T: Real>(y: &mut [T], rows: usize, cols: usize) {
    let y = &mut y[..rows * cols];
    let mut max = y[..cols].to_vec();
    for row in y.chunks_exact(cols).skip(1) {
        column_max(&mut max, row);
    }
    softmax_columns_from_max(y, &max);
}

/// `max = max(max, row)` elementwise (NaN in `row` is skipped, as in the softmax's maxima).
fn column_max<T: Real>(max: &mut [T], row: &[T]) {
    for (m, &v) in max.iter_mut().zip(row) {
        if v > *m {
            *m = v;
        }
    }
}

/// The softmax down the columns of `y` (rows of `max.len()`) given the column maxima: the
/// exponentials and their column sums, then a multiplication by the sums' reciprocals, each
/// pass along the rows.
fn softmax_columns_from_max<T: Real>(y: &mut [T], max: &[T]) {
    let cols = max.len();
    let mut sum = vec![T::ZERO; cols];
    for yr in y.chunks_exact_mut(cols) {
        for ((o, &m), s) in yr.iter_mut().zip(max).zip(sum.iter_mut()) {
            *o = (*o - m).exp();
            *s += *o;
        }
    }
    for s in sum.iter_mut() {
        *s = T::ONE / *s;
    }
    for yr in y.chunks_exact_mut(cols) {
        for (o, &r) in yr.iter_mut().zip(&sum) {
            *o *= r;
        }
    }
}

fn softmax_bwd<T: Real>(y: &[T], dy: &[T], (rows, cols): (usize, usize)) -> Vec<T> {
    let mut dx = vec![T::from_f64(0.0); y.len()];
    let m = rows * cols;
    dx.par_chunks_mut(m).zip(y.par_chunks(m)).zip(dy.par_chunks(m)).for_each(|((dx, y), dy)| {
        let mut dot = vec![T::from_f64(0.0); cols];
        for (yr, gr) in y.chunks_exact(cols).zip(dy.chunks_exact(cols)) {
            for ((d, &a), &b) in dot.iter_mut().zip(yr).zip(gr) {
                *d += a * b;
            }
        }
        for ((o, yr), gr) in
            dx.chunks_exact_mut(cols).zip(y.chunks_exact(cols)).zip(dy.chunks_exact(cols))
        {
            for (((o, &a), &b), &d) in o.iter_mut().zip(yr).zip(gr).zip(&dot) {
                *o = a * (b - d);
            }
        }
    });
    dx
}

impl CustomOp1 for SoftmaxColumns {
    fn name(&self) -> &'static str {
        "softmax-columns"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let mat = matrix(layout.dims());
        let out = match storage {
            CpuStorage::F32(_) => {
                CpuStorage::F32(softmax_fwd(train::cpu::slice(storage, layout)?, mat))
            }
            CpuStorage::F64(_) => {
                CpuStorage::F64(softmax_fwd(train::cpu::slice(storage, layout)?, mat))
            }
            other => candle_core::bail!("softmax-columns: unsupported dtype {:?}", other.dtype()),
        };
        Ok((out, layout.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let mat = matrix(res.dims());
        let dx = match res.dtype() {
            DType::F32 => {
                let v = train::cpu::with_slice(res, |y: &[f32]| {
                    train::cpu::with_slice(grad, |dy: &[f32]| softmax_bwd(y, dy, mat))
                })??;
                Tensor::from_vec(v, res.shape(), res.device())?
            }
            _ => {
                let v = train::cpu::with_slice(res, |y: &[f64]| {
                    train::cpu::with_slice(grad, |dy: &[f64]| softmax_bwd(y, dy, mat))
                })??;
                Tensor::from_vec(v, res.shape(), res.device())?
            }
        };
        Ok(Some(dx))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    use crate::testing::normal_f64 as values;

    /// A block in f64 with weights of order 0.5 and γ away from 0.
    fn block(c: usize) -> SelfAttention {
        let mut k = 40;
        let mut var = |shape: &[usize]| {
            k += 1;
            Var::from_tensor(&(values(shape, k) * 0.5).unwrap()).unwrap()
        };
        SelfAttention {
            channels: c,
            w_f: var(&[c / 8, c]),
            b_f: var(&[c / 8]),
            w_g: var(&[c / 8, c]),
            b_g: var(&[c / 8]),
            w_h: var(&[c, c]),
            b_h: var(&[c]),
            gamma: Var::from_tensor(&Tensor::new(&[0.7f64], &Device::Cpu).unwrap()).unwrap(),
        }
    }

    /// The equations of the module docs as loops over positions and channels.
    fn naive(b: &SelfAttention, x: &Tensor) -> Vec<f64> {
        let (n, c, hh, ww) = x.dims4().unwrap();
        let p = hh * ww;
        let xs = x.flatten_all().unwrap().to_vec1::<f64>().unwrap();
        let m = |v: &Var| v.as_tensor().to_vec2::<f64>().unwrap();
        let v1 = |v: &Var| v.as_tensor().to_vec1::<f64>().unwrap();
        let (wf, wg, wh) = (m(&b.w_f), m(&b.w_g), m(&b.w_h));
        let (bf, bg, bh) = (v1(&b.b_f), v1(&b.b_g), v1(&b.b_h));
        let gamma = v1(&b.gamma)[0];
        let mut out = vec![0.0; xs.len()];
        for s in 0..n {
            let at = |ch: usize, i: usize| xs[(s * c + ch) * p + i];
            let proj = |w: &[Vec<f64>], bias: &[f64], i: usize| -> Vec<f64> {
                w.iter()
                    .zip(bias)
                    .map(|(row, b0)| b0 + (0..c).map(|ch| row[ch] * at(ch, i)).sum::<f64>())
                    .collect()
            };
            for j in 0..p {
                let gj = proj(&wg, &bg, j);
                let scores: Vec<f64> = (0..p)
                    .map(|i| proj(&wf, &bf, i).iter().zip(&gj).map(|(a, b)| a * b).sum())
                    .collect();
                let max = scores.iter().cloned().fold(f64::MIN, f64::max);
                let z: f64 = scores.iter().map(|v| (v - max).exp()).sum();
                for ch in 0..c {
                    let o: f64 =
                        (0..p).map(|i| (scores[i] - max).exp() / z * proj(&wh, &bh, i)[ch]).sum();
                    out[(s * c + ch) * p + j] = gamma * o + at(ch, j);
                }
            }
        }
        out
    }

    #[test]
    fn the_block_matches_a_naive_loop() {
        let b = block(16);
        let x = values(&[2, 16, 3, 4], 1);
        let got = b.forward(&x).unwrap().flatten_all().unwrap().to_vec1::<f64>().unwrap();
        let want = naive(&b, &x);
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!((g - w).abs() < 1e-10, "{i}: {g} vs {w}");
        }
    }

    #[test]
    fn the_column_softmax_and_its_gradient_match_candles_and_finite_differences() {
        let x = values(&[3, 4, 7], 11);
        let fused = softmax_columns(&x).unwrap();
        let composite = candle_nn::ops::softmax(&x, candle_core::D::Minus2).unwrap();
        let diff = (fused - composite).unwrap().abs().unwrap().max_all().unwrap();
        assert!(diff.to_scalar::<f64>().unwrap() < 1e-15);
        let probe = values(&[3, 4, 7], 12);
        let f =
            |t: &[Tensor]| (softmax_columns(&t[0]).unwrap() * &probe).unwrap().sum_all().unwrap();
        train::gradcheck::check_gradients(&[x], &f, 40, 1e-6);
        // f32 against the composition.
        let x32 = values(&[2, 5, 9], 13).to_dtype(DType::F32).unwrap();
        let a = softmax_columns(&x32).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = candle_nn::ops::softmax(&x32, candle_core::D::Minus2).unwrap();
        for (a, b) in a.iter().zip(b.flatten_all().unwrap().to_vec1::<f32>().unwrap()) {
            assert!((a - b).abs() < 1e-7, "{a} vs {b}");
        }
    }

    /// The block's output and the gradients of `Σ probe ⊙ y` in x and every variable, through
    /// `attend` or `attend_composed`.
    fn output_and_gradients(
        b: &SelfAttention,
        x: &Var,
        probe: &Tensor,
        fused: bool,
    ) -> Vec<Vec<f64>> {
        let t = |v: &Var| v.as_tensor().clone();
        let weights = [t(&b.w_f), t(&b.w_g), t(&b.w_h)];
        let rest = [t(&b.b_f), t(&b.b_g), t(&b.b_h), t(&b.gamma)];
        let y = if fused {
            attend(x.as_tensor(), &weights, &rest).unwrap()
        } else {
            attend_composed(x.as_tensor(), &weights, &rest).unwrap()
        };
        let grads = (&y * probe).unwrap().sum_all().unwrap().backward().unwrap();
        let flat = |t: &Tensor| {
            t.to_dtype(DType::F64).unwrap().flatten_all().unwrap().to_vec1::<f64>().unwrap()
        };
        let mut out = vec![flat(&y)];
        for v in std::iter::once(x).chain(b.vars()) {
            out.push(flat(grads.get(v.as_tensor()).expect("a gradient for every input")));
        }
        out
    }

    #[test]
    fn the_fused_block_and_its_gradients_match_the_composition() {
        let b = block(16);
        let x = Var::from_tensor(&values(&[3, 16, 4, 5], 21)).unwrap();
        let probe = values(&[3, 16, 4, 5], 22);
        let fused = output_and_gradients(&b, &x, &probe, true);
        let composed = output_and_gradients(&b, &x, &probe, false);
        for (i, (f, c)) in fused.iter().zip(&composed).enumerate() {
            assert_eq!(f.len(), c.len());
            for (a, b) in f.iter().zip(c) {
                assert!((a - b).abs() < 1e-11 * (1.0 + b.abs()), "output/gradient {i}: {a} vs {b}");
            }
        }
        // f32, to f32 rounding (of the largest value: b_f's gradient is 0 but for rounding, the
        // softmax being invariant to it).
        let to32 =
            |v: &Var| Var::from_tensor(&v.as_tensor().to_dtype(DType::F32).unwrap()).unwrap();
        let b32 = SelfAttention {
            channels: 16,
            w_f: to32(&b.w_f),
            b_f: to32(&b.b_f),
            w_g: to32(&b.w_g),
            b_g: to32(&b.b_g),
            w_h: to32(&b.w_h),
            b_h: to32(&b.b_h),
            gamma: to32(&b.gamma),
        };
        let probe32 = probe.to_dtype(DType::F32).unwrap();
        let fused = output_and_gradients(&b32, &to32(&x), &probe32, true);
        for (i, (f, c)) in fused.iter().zip(&composed).enumerate() {
            let scale = c.iter().fold(0f64, |m, v| m.max(v.abs()));
            for (a, b) in f.iter().zip(c) {
                assert!(
                    (a - b).abs() < 1e-4 * scale.max(1.0),
                    "f32 output/gradient {i}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn frozen_weights_take_no_gradient_and_the_input_still_does() {
        let b = block(8);
        let x = Var::from_tensor(&values(&[2, 8, 3, 3], 31)).unwrap();
        let y = b.forward_frozen(x.as_tensor(), true).unwrap();
        let grads = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        assert!(b.vars().iter().all(|v| grads.get(v.as_tensor()).is_none()));
        let frozen =
            grads.get(x.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f64>().unwrap();
        let y = b.forward(x.as_tensor()).unwrap();
        let grads = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        let free =
            grads.get(x.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f64>().unwrap();
        assert_eq!(frozen, free);
        assert!(b.vars().iter().all(|v| grads.get(v.as_tensor()).is_some()));
    }

    #[test]
    fn a_new_block_is_the_identity() {
        let dev = Device::Cpu;
        let mut init = Init::new(2, &dev);
        let b = SelfAttention::new(&mut init, "attn", 8).unwrap();
        let x = values(&[1, 8, 2, 2], 3).to_dtype(DType::F32).unwrap();
        let y = b.forward(&x).unwrap();
        assert_eq!(
            y.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            x.flatten_all().unwrap().to_vec1::<f32>().unwrap()
        );
        assert_eq!(init.vars.len(), b.vars().len());
        assert!(SelfAttention::new(&mut init, "small", 4).is_err());
    }

    #[test]
    fn gradients_in_the_biases_and_gamma_match_finite_differences() {
        let b = block(8);
        let x = values(&[2, 8, 2, 3], 18);
        let probe = values(&[2, 8, 2, 3], 19);
        let t = |v: &Var| v.as_tensor().clone();
        let weights = [t(&b.w_f), t(&b.w_g), t(&b.w_h)];
        let f = |t: &[Tensor]| {
            let rest = [t[0].clone(), t[1].clone(), t[2].clone(), t[3].clone()];
            (attend(&x, &weights, &rest).unwrap() * &probe).unwrap().sum_all().unwrap()
        };
        let inputs = [t(&b.b_f), t(&b.b_g), t(&b.b_h), t(&b.gamma)];
        train::gradcheck::check_gradients(&inputs, &f, 8, 1e-6);
    }

    #[test]
    fn gradients_match_finite_differences() {
        let b = block(8);
        let probe = values(&[2, 8, 2, 3], 9);
        let f = |t: &[Tensor]| {
            (b.forward_with(&t[0], &t[1], &t[2], &t[3]).unwrap() * &probe)
                .unwrap()
                .sum_all()
                .unwrap()
        };
        let inputs = [
            values(&[2, 8, 2, 3], 8),
            b.w_f.as_tensor().clone(),
            b.w_g.as_tensor().clone(),
            b.w_h.as_tensor().clone(),
        ];
        train::gradcheck::check_gradients(&inputs, &f, 12, 1e-6);
    }
}
