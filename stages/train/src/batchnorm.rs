//! Batch normalization over the channel axis of (N, C, …) tensors (5-D for the 3-D convolution
//! layers), fused with the activation that follows it, with running statistics for evaluation
//! mode.
//!
//! Training mode normalizes with the batch mean and biased variance and moves the running
//! statistics by momentum 0.1 toward the batch mean and the unbiased variance (PyTorch's
//! convention); evaluation mode uses the running statistics. On the CPU, training mode is one
//! custom op (statistics, normalization, affine and activation in two passes; the backward in
//! two more), parallel over channels and chunks with a fixed reduction order per channel, so
//! results do not depend on the thread count. On other devices the same function is composed
//! of candle ops ([`bn_act_composite`]), which is also the oracle of the tests.

use std::sync::{Arc, Mutex};

use candle_core::{CpuStorage, CustomOp3, DType, Device, Layout, Result, Shape, Tensor, Var};
use rayon::prelude::*;

use crate::cpu;
use crate::Init;

/// The slope of LeakyReLU for negative inputs.
pub const LEAKY_SLOPE: f32 = 0.2;
/// Added to the variance before the square root.
pub const EPS: f64 = 1e-5;
/// How far the running statistics move toward each batch's.
pub const MOMENTUM: f64 = 0.1;

/// The activation applied after the normalization.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    Identity,
    Relu,
    /// LeakyReLU with slope [`LEAKY_SLOPE`].
    LeakyRelu,
    /// tanh (a generator's output layer), on the CPU by [`crate::math::tanh_f32`], which
    /// vectorizes (within a few ulp of the exact value).
    Tanh,
}

impl Activation {
    #[inline]
    pub(crate) fn apply(self, v: f32) -> f32 {
        match self {
            Activation::Identity => v,
            // Not `v.max(0.0)`, which turns NaN into 0 and would hide a diverged run.
            Activation::Relu => {
                if v <= 0.0 {
                    0.0
                } else {
                    v
                }
            }
            Activation::LeakyRelu => {
                if v > 0.0 {
                    v
                } else {
                    v * LEAKY_SLOPE
                }
            }
            Activation::Tanh => crate::math::tanh_f32(v),
        }
    }

    /// The derivative, read off the output (for the piecewise-linear ones the sign of the
    /// output is the sign of the input; tanh's is 1 − y²).
    #[inline]
    pub(crate) fn derivative_from_output(self, y: f32) -> f32 {
        match self {
            Activation::Identity => 1.0,
            Activation::Relu => {
                if y > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
            Activation::LeakyRelu => {
                if y > 0.0 {
                    1.0
                } else {
                    LEAKY_SLOPE
                }
            }
            Activation::Tanh => 1.0 - y * y,
        }
    }

    /// The activation as candle ops.
    pub fn apply_tensor(self, x: &Tensor) -> Result<Tensor> {
        match self {
            Activation::Identity => Ok(x.clone()),
            Activation::Relu => x.relu(),
            Activation::LeakyRelu => {
                let pos = x.relu()?;
                let neg = x.sub(&pos)?;
                pos + (neg * LEAKY_SLOPE as f64)?
            }
            Activation::Tanh => x.tanh(),
        }
    }
}

/// A batch-norm layer: learned scale γ and shift β per channel, and running statistics.
pub struct BatchNorm {
    pub gamma: Var,
    pub beta: Var,
    pub running_mean: Tensor,
    pub running_var: Tensor,
}

impl BatchNorm {
    pub fn channels(&self) -> usize {
        self.gamma.as_tensor().elem_count()
    }

    /// Training mode: normalize with the batch statistics, apply `act`, update the running
    /// statistics. With `frozen`, γ and β take no gradient (gradients still flow to `x`).
    pub fn forward_train(&mut self, x: &Tensor, act: Activation, frozen: bool) -> Result<Tensor> {
        let (gamma, beta) = if frozen {
            (self.gamma.as_detached_tensor(), self.beta.as_detached_tensor())
        } else {
            (self.gamma.as_tensor().clone(), self.beta.as_tensor().clone())
        };
        let (y, mean, var) = bn_act_train(x, &gamma, &beta, act)?;
        let dims = x.dims();
        let m = (dims[0] * dims[2..].iter().product::<usize>()) as f64;
        let unbiased = if m > 1.0 { (var * (m / (m - 1.0)))? } else { var };
        self.running_mean =
            ((&self.running_mean * (1.0 - MOMENTUM))? + (mean.detach() * MOMENTUM)?)?;
        self.running_var =
            ((&self.running_var * (1.0 - MOMENTUM))? + (unbiased.detach() * MOMENTUM)?)?;
        Ok(y)
    }

    /// Evaluation mode: normalize with the running statistics, then apply `act`.
    pub fn forward_eval(&self, x: &Tensor, act: Activation) -> Result<Tensor> {
        self.forward_eval_with(x, act, false)
    }

    /// Evaluation mode; with `frozen`, γ and β take no gradient (gradients still flow to `x`).
    pub fn forward_eval_with(&self, x: &Tensor, act: Activation, frozen: bool) -> Result<Tensor> {
        let (gamma, beta) = if frozen {
            (self.gamma.as_detached_tensor(), self.beta.as_detached_tensor())
        } else {
            (self.gamma.as_tensor().clone(), self.beta.as_tensor().clone())
        };
        let shape = channel_shape(x);
        let scale = (self.running_var.affine(1.0, EPS)?.sqrt()?.recip()? * gamma)?;
        let shift = (beta - (&self.running_mean * &scale)?)?;
        let y = x
            .broadcast_mul(&scale.reshape(shape.clone())?)?
            .broadcast_add(&shift.reshape(shape)?)?;
        act.apply_tensor(&y)
    }
}

/// (1, C, 1, …) for broadcasting per-channel values against `x`.
fn channel_shape(x: &Tensor) -> Vec<usize> {
    let mut s = vec![1; x.rank()];
    s[1] = x.dims()[1];
    s
}

/// Training-mode batch norm and activation: returns the output, the batch mean and the batch
/// (biased) variance per channel. Uses the fused kernel on the CPU.
pub fn bn_act_train(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    act: Activation,
) -> Result<(Tensor, Tensor, Tensor)> {
    if !matches!(x.device(), Device::Cpu) {
        return bn_act_composite(x, gamma, beta, act);
    }
    let saved = Arc::new(Mutex::new(None));
    let op = BnAct { act, saved: saved.clone() };
    let y = x.contiguous()?.apply_op3(gamma, beta, op)?;
    let stats = saved.lock().expect("batch-norm statistics lock").clone();
    let stats = stats.ok_or_else(|| candle_core::Error::Msg("batch norm ran no forward".into()))?;
    let c = stats.mean.len();
    let mean = Tensor::from_vec(stats.mean, c, x.device())?;
    let var = Tensor::from_vec(stats.var, c, x.device())?;
    Ok((y, mean, var))
}

/// Training-mode batch norm and activation composed of candle ops (any device; the oracle of
/// the fused kernel).
pub fn bn_act_composite(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    act: Activation,
) -> Result<(Tensor, Tensor, Tensor)> {
    let dims = x.dims().to_vec();
    let (n, c) = (dims[0], dims[1]);
    let s: usize = dims[2..].iter().product();
    let m = (n * s) as f64;
    let x3 = x.reshape((n, c, s))?;
    let mean = (x3.sum_keepdim(2)?.sum_keepdim(0)? / m)?;
    let centered = x3.broadcast_sub(&mean)?;
    let var = (centered.sqr()?.sum_keepdim(2)?.sum_keepdim(0)? / m)?;
    let inv = var.affine(1.0, EPS)?.sqrt()?.recip()?;
    let xhat = centered.broadcast_mul(&inv)?;
    let y =
        xhat.broadcast_mul(&gamma.reshape((1, c, 1))?)?.broadcast_add(&beta.reshape((1, c, 1))?)?;
    let y = act.apply_tensor(&y)?.reshape(dims)?;
    Ok((y, mean.flatten_all()?, var.flatten_all()?))
}

#[derive(Clone)]
struct Saved {
    mean: Vec<f32>,
    var: Vec<f32>,
    invstd: Vec<f32>,
}

struct BnAct {
    act: Activation,
    saved: Arc<Mutex<Option<Saved>>>,
}

/// (N, C, S) of a tensor shape.
pub(crate) fn ncs(shape: &Shape) -> (usize, usize, usize) {
    let d = shape.dims();
    (d[0], d[1], d[2..].iter().product())
}

/// Per-channel sums over (n, s) of `f(n, c, chunk)`, each channel summed sequentially in f64.
fn per_channel<F>(n: usize, c: usize, f: F) -> Vec<f64>
where
    F: Fn(usize, usize) -> f64 + Sync,
{
    (0..c).into_par_iter().map(|ch| (0..n).map(|i| f(i, ch)).sum::<f64>()).collect()
}

/// Accumulator lanes of [`lane_sum`]: independent partial sums, so that the additions do not
/// wait on each other (a single running sum is bound by the latency of one add per element).
const LANES: usize = 8;

/// `Σ f(i)` over `0..len` in [`LANES`] interleaved partial sums (element `i` into lane
/// `i mod LANES`), added up in lane order: a fixed order, whatever the thread count.
#[inline]
pub(crate) fn lane_sum<const K: usize>(len: usize, f: impl Fn(usize) -> [f64; K]) -> [f64; K] {
    let mut acc = [[0f64; K]; LANES];
    let full = len / LANES * LANES;
    for base in (0..full).step_by(LANES) {
        for (l, a) in acc.iter_mut().enumerate() {
            let v = f(base + l);
            for k in 0..K {
                a[k] += v[k];
            }
        }
    }
    for (l, i) in (full..len).enumerate() {
        let v = f(i);
        for k in 0..K {
            acc[l][k] += v[k];
        }
    }
    let mut total = [0f64; K];
    for a in &acc {
        for k in 0..K {
            total[k] += a[k];
        }
    }
    total
}

impl CustomOp3 for BnAct {
    fn name(&self) -> &'static str {
        "batch-norm-act"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x: &[f32] = cpu::slice(s1, l1)?;
        let gamma: &[f32] = cpu::slice(s2, l2)?;
        let beta: &[f32] = cpu::slice(s3, l3)?;
        let (n, c, s) = ncs(l1.shape());
        let m = (n * s) as f64;
        let chunk = |i: usize, ch: usize| &x[(i * c + ch) * s..(i * c + ch + 1) * s];
        let sums = per_channel(n, c, |i, ch| {
            let x = chunk(i, ch);
            lane_sum(x.len(), |j| [x[j] as f64])[0]
        });
        let mean: Vec<f64> = sums.iter().map(|v| v / m).collect();
        let sq = per_channel(n, c, |i, ch| {
            let (x, mu) = (chunk(i, ch), mean[ch]);
            lane_sum(x.len(), |j| [(x[j] as f64 - mu).powi(2)])[0]
        });
        let var: Vec<f64> = sq.iter().map(|v| v / m).collect();
        let invstd: Vec<f64> = var.iter().map(|v| 1.0 / (v + EPS).sqrt()).collect();
        let mut y = vec![0f32; x.len()];
        let act = self.act;
        y.par_chunks_mut(s.max(1)).zip(x.par_chunks(s.max(1))).enumerate().for_each(
            |(idx, (out, inp))| {
                let ch = idx % c;
                let a = (invstd[ch] * gamma[ch] as f64) as f32;
                let b = beta[ch] - (mean[ch] as f32) * a;
                for (o, &v) in out.iter_mut().zip(inp) {
                    *o = act.apply(v * a + b);
                }
            },
        );
        *self.saved.lock().expect("batch-norm statistics lock") = Some(Saved {
            mean: mean.iter().map(|&v| v as f32).collect(),
            var: var.iter().map(|&v| v as f32).collect(),
            invstd: invstd.iter().map(|&v| v as f32).collect(),
        });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let saved = self.saved.lock().expect("batch-norm statistics lock").clone();
        let saved =
            saved.ok_or_else(|| candle_core::Error::Msg("batch norm ran no forward".into()))?;
        let (n, c, s) = ncs(x.shape());
        let m = (n * s) as f64;
        let act = self.act;
        let gamma_v = gamma.to_vec1::<f32>()?;
        let (dx, dgamma, dbeta) = cpu::with_slice(x, |x: &[f32]| {
            cpu::with_slice(res, |y: &[f32]| {
                cpu::with_slice(grad_res, |dy: &[f32]| {
                    let idx = |i: usize, ch: usize| (i * c + ch) * s..(i * c + ch + 1) * s;
                    let sums: Vec<(f64, f64)> = (0..c)
                        .into_par_iter()
                        .map(|ch| {
                            let (mu, inv) = (saved.mean[ch], saved.invstd[ch]);
                            let mut db = 0f64;
                            let mut dg = 0f64;
                            for i in 0..n {
                                let r = idx(i, ch);
                                let (x, y, dy) = (&x[r.clone()], &y[r.clone()], &dy[r]);
                                let [cb, cg] = lane_sum(x.len(), |j| {
                                    let d = dy[j] * act.derivative_from_output(y[j]);
                                    [d as f64, (d * (x[j] - mu) * inv) as f64]
                                });
                                db += cb;
                                dg += cg;
                            }
                            (db, dg)
                        })
                        .collect();
                    let mut dx = vec![0f32; x.len()];
                    dx.par_chunks_mut(s.max(1)).enumerate().for_each(|(k, out)| {
                        let ch = k % c;
                        let r = k * s..(k + 1) * s;
                        let (mu, inv) = (saved.mean[ch], saved.invstd[ch]);
                        let scale = gamma_v[ch] * inv;
                        let mb = (sums[ch].0 / m) as f32;
                        let mg = (sums[ch].1 / m) as f32;
                        for (((o, &xv), &yv), &g) in
                            out.iter_mut().zip(&x[r.clone()]).zip(&y[r.clone()]).zip(&dy[r])
                        {
                            let d = g * act.derivative_from_output(yv);
                            let xhat = (xv - mu) * inv;
                            *o = scale * (d - mb - xhat * mg);
                        }
                    });
                    let dgamma: Vec<f32> = sums.iter().map(|v| v.1 as f32).collect();
                    let dbeta: Vec<f32> = sums.iter().map(|v| v.0 as f32).collect();
                    (dx, dgamma, dbeta)
                })
            })
        })???;
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(dx, x.shape(), dev)?),
            Some(Tensor::from_vec(dgamma, c, dev)?),
            Some(Tensor::from_vec(dbeta, c, dev)?),
        ))
    }
}

/// Train mode (batch statistics, running statistics updated) or evaluation mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Train,
    Eval,
}

/// The seeded variable builder with the batch-norm layer on top: γ ~ N(1, 0.02), β = 0,
/// running mean 0 and variance 1, named `<prefix>.weight`, `.bias`, `.running_mean`, `.running_var`.
pub trait BatchNormInit {
    fn batch_norm(&mut self, prefix: &str, c: usize) -> Result<(String, BatchNorm)>;
}

impl BatchNormInit for Init<'_> {
    fn batch_norm(&mut self, prefix: &str, c: usize) -> Result<(String, BatchNorm)> {
        let gamma = self.normal(&format!("{prefix}.weight"), &[c], 1.0, 0.02)?;
        let beta = self.constant(&format!("{prefix}.bias"), &[c], 0.0)?;
        let bn = BatchNorm {
            gamma,
            beta,
            running_mean: Tensor::zeros(c, DType::F32, self.device)?,
            running_var: Tensor::ones(c, DType::F32, self.device)?,
        };
        Ok((prefix.to_string(), bn))
    }
}

/// Running statistics of named layers by name (`<prefix>.running_mean`, `<prefix>.running_var`).
pub fn buffers(bns: &[(String, BatchNorm)]) -> Vec<(String, Tensor)> {
    let mut out = Vec::new();
    for (p, bn) in bns {
        out.push((format!("{p}.running_mean"), bn.running_mean.clone()));
        out.push((format!("{p}.running_var"), bn.running_var.clone()));
    }
    out
}

pub fn set_buffer(bns: &mut [(String, BatchNorm)], name: &str, t: Tensor) -> bool {
    for (p, bn) in bns.iter_mut() {
        if let Some(stat) = name.strip_prefix(p.as_str()) {
            match stat {
                ".running_mean" => bn.running_mean = t,
                ".running_var" => bn.running_var = t,
                _ => return false,
            }
            return true;
        }
    }
    false
}

pub fn bn_forward(
    bn: &mut BatchNorm,
    x: &Tensor,
    act: Activation,
    mode: Mode,
    frozen: bool,
) -> Result<Tensor> {
    match mode {
        Mode::Train => bn.forward_train(x, act, frozen),
        Mode::Eval => bn.forward_eval_with(x, act, frozen),
    }
}
