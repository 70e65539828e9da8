//! The generator and discriminator of the paper (figures 1 and 2), sized by an
//! [`Architecture`], with seeded initialization keyed by variable name: convolution and linear
//! weights N(0, 0.02), batch-norm γ ~ N(1, 0.02), biases and β zero; minibatch
//! discrimination θ ~ N(0, 0.05) (the reference implementation's), log-scale 0, bias −1.

use candle_core::{Device, Result, Tensor, Var};
use conv3d::{conv3d, conv_transpose3d, Conv3dParams, ConvTranspose3dParams};

use crate::arch::Architecture;
use crate::mbd::MinibatchDiscrimination;
pub use train::batchnorm::Mode;
use train::batchnorm::{bn_forward, buffers, set_buffer, Activation, BatchNorm, BatchNormInit};
use train::Init;

pub(crate) const DOWN: Conv3dParams = Conv3dParams { stride: 2, padding: 1 };
const UP: ConvTranspose3dParams =
    ConvTranspose3dParams { stride: 2, padding: 1, output_padding: 0 };

/// z (N, z_dim) → densities (N, 1, r, r, r) in (0, 1).
pub struct Generator {
    pub vars: Vec<(String, Var)>,
    fc_w: Var,
    fc_b: Var,
    deconvs: Vec<Var>,
    out_bias: Var,
    bns: Vec<(String, BatchNorm)>,
    g0: usize,
}

impl Generator {
    pub fn new(arch: &Architecture, seed: u64, device: &Device) -> Result<Self> {
        let mut b = Init::new(seed, device);
        let g = &arch.g_widths;
        let l = arch.layers();
        let k = crate::arch::KERNEL;
        let fc_w = b.normal("generator.fc.weight", &[64 * g[0], arch.z_dim], 0.0, 0.02)?;
        let fc_b = b.constant("generator.fc.bias", &[64 * g[0]], 0.0)?;
        let mut bns = vec![b.batch_norm("generator.bn0", g[0])?];
        let mut deconvs = Vec::new();
        for i in 1..l {
            deconvs.push(b.normal(
                &format!("generator.deconv{i}.weight"),
                &[g[i - 1], g[i], k, k, k],
                0.0,
                0.02,
            )?);
            bns.push(b.batch_norm(&format!("generator.bn{i}"), g[i])?);
        }
        deconvs.push(b.normal(
            &format!("generator.deconv{l}.weight"),
            &[g[l - 1], 1, k, k, k],
            0.0,
            0.02,
        )?);
        let out_bias = b.constant(&format!("generator.deconv{l}.bias"), &[1], 0.0)?;
        Ok(Self { vars: b.vars, fc_w, fc_b, deconvs, out_bias, bns, g0: g[0] })
    }

    pub fn forward(&mut self, z: &Tensor, mode: Mode) -> Result<Tensor> {
        let n = z.dim(0)?;
        let wt = self.fc_w.as_tensor().t()?;
        let h = if matches!(mode, Mode::Eval) && n > 1 {
            // One row at a time when sampling: the GEMM's blocking depends on the row count, and
            // an object must not depend on the batch it was drawn in (1-ulp differences otherwise).
            let rows = (0..n)
                .map(|i| conv3d::matmul(&z.narrow(0, i, 1)?, &wt))
                .collect::<Result<Vec<_>>>()?;
            Tensor::cat(&rows, 0)?
        } else {
            conv3d::matmul(z, &wt)?
        };
        let h = h.broadcast_add(self.fc_b.as_tensor())?;
        let mut h = h.reshape((n, self.g0, 4, 4, 4))?;
        let last = self.deconvs.len() - 1;
        h = bn_forward(&mut self.bns[0].1, &h, Activation::Relu, mode, false)?;
        for (i, w) in self.deconvs.iter().enumerate() {
            h = conv_transpose3d(&h, w.as_tensor(), UP)?;
            if i < last {
                h = bn_forward(&mut self.bns[i + 1].1, &h, Activation::Relu, mode, false)?;
            }
        }
        let h = h.broadcast_add(&self.out_bias.as_tensor().reshape((1, 1, 1, 1, 1))?)?;
        candle_nn::ops::sigmoid(&h)
    }

    pub fn buffers(&self) -> Vec<(String, Tensor)> {
        buffers(&self.bns)
    }

    pub fn set_buffer(&mut self, name: &str, t: Tensor) -> bool {
        set_buffer(&mut self.bns, name, t)
    }
}

/// Densities (N, 1, r, r, r) → logits (N).
pub struct Discriminator {
    pub vars: Vec<(String, Var)>,
    convs: Vec<Var>,
    /// Per layer: batch norm index or bias.
    norms: Vec<Norm>,
    bns: Vec<(String, BatchNorm)>,
    mbd: MinibatchDiscrimination,
    fc_w: Var,
    fc_b: Var,
}

enum Norm {
    Batch(usize),
    Bias(Var),
}

impl Discriminator {
    pub fn new(arch: &Architecture, seed: u64, device: &Device) -> Result<Self> {
        let mut b = Init::new(seed, device);
        let d = &arch.d_widths;
        let k = crate::arch::KERNEL;
        let mut convs = Vec::new();
        let mut norms = Vec::new();
        let mut bns = Vec::new();
        for i in 1..=arch.layers() {
            let cin = if i == 1 { 1 } else { d[i - 2] };
            convs.push(b.normal(
                &format!("discriminator.conv{i}.weight"),
                &[d[i - 1], cin, k, k, k],
                0.0,
                0.02,
            )?);
            if i > 1 || arch.d_first_batch_norm {
                bns.push(b.batch_norm(&format!("discriminator.bn{i}"), d[i - 1])?);
                norms.push(Norm::Batch(bns.len() - 1));
            } else {
                norms.push(Norm::Bias(b.constant(
                    &format!("discriminator.conv{i}.bias"),
                    &[d[i - 1]],
                    0.0,
                )?));
            }
        }
        let (a, kb, kc) = (arch.d_features(), arch.mbd_kernels, arch.mbd_kernel_dim);
        let mbd = MinibatchDiscrimination {
            theta: b.normal("discriminator.mbd.theta", &[a, kb, kc], 0.0, 0.05)?,
            log_scale: b.constant("discriminator.mbd.log_scale", &[kb, kc], 0.0)?,
            bias: b.constant("discriminator.mbd.bias", &[kb], -1.0)?,
        };
        let fc_w = b.normal("discriminator.fc.weight", &[1, a + kb], 0.0, 0.02)?;
        let fc_b = b.constant("discriminator.fc.bias", &[1], 0.0)?;
        Ok(Self { vars: b.vars, convs, norms, bns, mbd, fc_w, fc_b })
    }

    /// With `frozen`, the discriminator's parameters take no gradient (the generator step);
    /// gradients still flow to `x`.
    pub fn forward(&mut self, x: &Tensor, mode: Mode, frozen: bool) -> Result<Tensor> {
        let pick = |v: &Var| if frozen { v.as_detached_tensor() } else { v.as_tensor().clone() };
        let mut h = x.clone();
        for (w, norm) in self.convs.iter().zip(&self.norms) {
            h = conv3d(&h, &pick(w), DOWN)?;
            h = match norm {
                Norm::Batch(i) => {
                    bn_forward(&mut self.bns[*i].1, &h, Activation::LeakyRelu, mode, frozen)?
                }
                Norm::Bias(b) => {
                    let c = b.as_tensor().elem_count();
                    let h = h.broadcast_add(&pick(b).reshape((1, c, 1, 1, 1))?)?;
                    Activation::LeakyRelu.apply_tensor(&h)?
                }
            };
        }
        let h = h.flatten_from(1)?;
        let h = self.mbd.forward(&h, frozen)?;
        let logits =
            conv3d::matmul(&h, &pick(&self.fc_w).t()?)?.broadcast_add(&pick(&self.fc_b))?;
        logits.flatten_all()
    }

    pub fn buffers(&self) -> Vec<(String, Tensor)> {
        buffers(&self.bns)
    }

    pub fn set_buffer(&mut self, name: &str, t: Tensor) -> bool {
        set_buffer(&mut self.bns, name, t)
    }
}
