//! Adam (Kingma and Ba), with PyTorch's update formula:
//! m ← β₁m + (1−β₁)g, v ← β₂v + (1−β₂)g², p ← p − (lr/(1−β₁ᵗ)) · m / (√v/√(1−β₂ᵗ) + ε).
//! Our own rather than candle-nn's `AdamW` because the moments must go into the checkpoint.
//!
//! On the CPU the moments live in host vectors and the update is one in-place pass over
//! parameter, gradient and moments (elementwise, so independent of the thread count); on other
//! devices it is composed of candle ops.

use std::sync::Mutex;

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, InplaceOp1, Layout, Result, Tensor, Var};
use rayon::prelude::*;

use crate::checkpoint::{self, Tensors};
use crate::cpu;

/// Hyper-parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl AdamConfig {
    /// The 3D-GAN setting: β₁ = 0.5, β₂ = 0.999, ε = 1e-8.
    pub fn gan(lr: f64) -> Self {
        Self { lr, beta1: 0.5, beta2: 0.999, eps: 1e-8 }
    }
}

/// The first and second moment of one parameter.
pub enum Moments {
    Host { m: Vec<f32>, v: Vec<f32> },
    Device { m: Tensor, v: Tensor },
}

impl Moments {
    /// Both moments as tensors of the parameter's shape (for the checkpoint).
    pub fn tensors(&self, like: &Tensor) -> Result<(Tensor, Tensor)> {
        match self {
            Moments::Host { m, v } => Ok((
                Tensor::from_vec(m.clone(), like.shape(), like.device())?,
                Tensor::from_vec(v.clone(), like.shape(), like.device())?,
            )),
            Moments::Device { m, v } => Ok((m.clone(), v.clone())),
        }
    }
}

/// An Adam optimizer over a named list of variables.
pub struct Adam {
    pub config: AdamConfig,
    pub vars: Vec<(String, Var)>,
    pub moments: Vec<Moments>,
    /// Updates done so far.
    pub step: u64,
}

impl Adam {
    /// Fresh state (zero moments, step 0).
    pub fn new(vars: Vec<(String, Var)>, config: AdamConfig) -> Result<Self> {
        let moments =
            vars.iter().map(|(_, v)| zero_moments(v.as_tensor())).collect::<Result<Vec<_>>>()?;
        Ok(Self { config, vars, moments, step: 0 })
    }

    /// Replace the moments of variable `i` (from a checkpoint).
    pub fn set_moments(&mut self, i: usize, m: &Tensor, v: &Tensor) -> Result<()> {
        let like = self.vars[i].1.as_tensor();
        self.moments[i] = if like.device().is_cpu() {
            Moments::Host { m: m.flatten_all()?.to_vec1()?, v: v.flatten_all()?.to_vec1()? }
        } else {
            Moments::Device { m: m.to_device(like.device())?, v: v.to_device(like.device())? }
        };
        Ok(())
    }

    /// Adds both moments of every variable to a checkpoint's tensors, as `adam.m.<name>` and
    /// `adam.v.<name>` (the step count is the model's to record in its metadata).
    pub fn save_moments(&self, tensors: &mut Tensors) -> crate::Result<()> {
        for ((name, var), mom) in self.vars.iter().zip(&self.moments) {
            let (m, v) = mom.tensors(var.as_tensor())?;
            checkpoint::put(tensors, format!("adam.m.{name}"), &m)?;
            checkpoint::put(tensors, format!("adam.v.{name}"), &v)?;
        }
        Ok(())
    }

    /// Reads the moments [`Adam::save_moments`] wrote (each of its variable's shape).
    pub fn load_moments(&mut self, tensors: &Tensors, what: &str) -> crate::Result<()> {
        for i in 0..self.vars.len() {
            let (name, var) = self.vars[i].clone();
            let (dims, device) = (var.as_tensor().dims(), var.as_tensor().device());
            let m = checkpoint::take(tensors, &format!("adam.m.{name}"), dims, device, what)?;
            let v = checkpoint::take(tensors, &format!("adam.v.{name}"), dims, device, what)?;
            self.set_moments(i, &m, &v)?;
        }
        Ok(())
    }

    /// One update from `grads`; variables without a gradient count as zero gradient.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step += 1;
        let t = self.step as i32;
        let c = self.config;
        let bc1 = 1.0 - c.beta1.powi(t);
        let bc2 = 1.0 - c.beta2.powi(t);
        let step_size = c.lr / bc1;
        let sqrt_bc2 = bc2.sqrt();
        for ((_, var), mom) in self.vars.iter().zip(self.moments.iter_mut()) {
            let zero;
            let grad = match grads.get(var.as_tensor()) {
                Some(g) => g,
                None => {
                    zero = var.as_tensor().zeros_like()?;
                    &zero
                }
            };
            match mom {
                Moments::Host { m, v } => {
                    let op = HostStep {
                        grad: grad.clone(),
                        moments: Mutex::new((m, v)),
                        beta1: c.beta1 as f32,
                        beta2: c.beta2 as f32,
                        one_minus_beta1: (1.0 - c.beta1) as f32,
                        one_minus_beta2: (1.0 - c.beta2) as f32,
                        eps: c.eps as f32,
                        step_size: step_size as f32,
                        sqrt_bc2: sqrt_bc2 as f32,
                    };
                    var.as_tensor().inplace_op1(&op)?;
                }
                Moments::Device { m, v } => {
                    *m = ((&*m * c.beta1)? + (grad * (1.0 - c.beta1))?)?;
                    *v = ((&*v * c.beta2)? + (grad.sqr()? * (1.0 - c.beta2))?)?;
                    let denom = ((v.sqrt()? / sqrt_bc2)? + c.eps)?;
                    let update = ((&*m / denom)? * step_size)?;
                    var.set(&(var.as_tensor() - update)?)?;
                }
            }
        }
        Ok(())
    }
}

fn zero_moments(like: &Tensor) -> Result<Moments> {
    if like.device().is_cpu() {
        let n = like.elem_count();
        Ok(Moments::Host { m: vec![0.0; n], v: vec![0.0; n] })
    } else {
        Ok(Moments::Device { m: like.zeros_like()?, v: like.zeros_like()? })
    }
}

struct HostStep<'a> {
    grad: Tensor,
    moments: Mutex<(&'a mut Vec<f32>, &'a mut Vec<f32>)>,
    beta1: f32,
    beta2: f32,
    /// 1 − β₁ and 1 − β₂ computed in f64 and rounded once, as PyTorch does with its Python
    /// floats: `1.0 - 0.999f32` is 0.000999987, 1.3e-5 off 0.001, and so is v after a first
    /// step (`tests/torch_step.rs` of the gan stages compares v to PyTorch's).
    one_minus_beta1: f32,
    one_minus_beta2: f32,
    eps: f32,
    step_size: f32,
    sqrt_bc2: f32,
}

const CHUNK: usize = 1 << 14;

impl InplaceOp1 for HostStep<'_> {
    fn name(&self) -> &'static str {
        "adam-step"
    }

    fn cpu_fwd(&self, storage: &mut CpuStorage, layout: &Layout) -> Result<()> {
        let (a, b) = layout
            .contiguous_offsets()
            .ok_or_else(|| candle_core::Error::Msg("adam: parameter not contiguous".into()))?;
        let p = match storage {
            CpuStorage::F32(p) => &mut p[a..b],
            _ => candle_core::bail!("adam: parameters must be f32"),
        };
        let mut guard = self.moments.lock().expect("adam moments lock");
        let (m, v) = &mut *guard;
        let (b1, b2, eps, ss, sb) =
            (self.beta1, self.beta2, self.eps, self.step_size, self.sqrt_bc2);
        let (c1, c2) = (self.one_minus_beta1, self.one_minus_beta2);
        cpu::with_slice(&self.grad, |g: &[f32]| {
            p.par_chunks_mut(CHUNK)
                .zip(m.par_chunks_mut(CHUNK))
                .zip(v.par_chunks_mut(CHUNK))
                .zip(g.par_chunks(CHUNK))
                .for_each(|(((p, m), v), g)| {
                    for i in 0..p.len() {
                        let gi = g[i];
                        m[i] = b1 * m[i] + c1 * gi;
                        v[i] = b2 * v[i] + c2 * gi * gi;
                        p[i] -= ss * m[i] / (v[i].sqrt() / sb + eps);
                    }
                });
        })
    }
}
