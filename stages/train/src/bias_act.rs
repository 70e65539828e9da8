//! A per-channel bias added to an (N, C, …) tensor, fused with the activation that follows it:
//! the layers without batch norm (a discriminator's convolutions, linear heads).
//!
//! As candle ops this is a broadcast add and, for LeakyReLU, four more ops, each a pass over the
//! tensor, and their backward a dozen more, with the bias gradient a strided sum over the batch
//! and spatial axes. On the CPU in f32 it is one custom op instead: one pass forward; backward,
//! one pass for the input gradient and a per-channel sum (each channel summed in a fixed order,
//! so independent of the thread count) for the bias gradient. Other devices and dtypes use the
//! composition ([`bias_act_composite`]), which is also the oracle of the tests.

use candle_core::{CpuStorage, CustomOp2, DType, Device, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::batchnorm::{lane_sum, ncs, Activation};
use crate::cpu;

/// `act(x + bias)` with `bias` (C) broadcast over the channel axis 1 of `x` (N, C, …).
pub fn bias_act(x: &Tensor, bias: &Tensor, act: Activation) -> Result<Tensor> {
    if !matches!(x.device(), Device::Cpu) || x.dtype() != DType::F32 || x.rank() < 2 {
        return bias_act_composite(x, bias, act);
    }
    x.contiguous()?.apply_op2(bias, BiasAct { act })
}

/// [`bias_act`] composed of candle ops (any device and dtype).
pub fn bias_act_composite(x: &Tensor, bias: &Tensor, act: Activation) -> Result<Tensor> {
    let mut shape = vec![1; x.rank()];
    shape[1] = bias.elem_count();
    act.apply_tensor(&x.broadcast_add(&bias.reshape(shape)?)?)
}

struct BiasAct {
    act: Activation,
}

impl CustomOp2 for BiasAct {
    fn name(&self) -> &'static str {
        "bias-act"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x: &[f32] = cpu::slice(s1, l1)?;
        let bias: &[f32] = cpu::slice(s2, l2)?;
        let (_, c, s) = ncs(l1.shape());
        if bias.len() != c {
            candle_core::bail!("bias-act: a bias of {} for {c} channels", bias.len());
        }
        let mut y = vec![0f32; x.len()];
        let act = self.act;
        // One sample per task; within it, channel by channel.
        let sample = (c * s).max(1);
        y.par_chunks_mut(sample).zip(x.par_chunks(sample)).for_each(|(out, inp)| {
            for ((o, i), &b) in out.chunks_mut(s).zip(inp.chunks(s)).zip(bias) {
                for (o, &v) in o.iter_mut().zip(i) {
                    *o = act.apply(v + b);
                }
            }
        });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        bias: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (n, c, s) = ncs(x.shape());
        let act = self.act;
        let dx = cpu::with_slice(res, |y: &[f32]| {
            cpu::with_slice(grad_res, |dy: &[f32]| {
                let mut dx = vec![0f32; y.len()];
                let sample = (c * s).max(1);
                dx.par_chunks_mut(sample)
                    .zip(y.par_chunks(sample))
                    .zip(dy.par_chunks(sample))
                    .for_each(|((o, y), dy)| {
                        for ((o, &y), &g) in o.iter_mut().zip(y).zip(dy) {
                            *o = g * act.derivative_from_output(y);
                        }
                    });
                dx
            })
        })??;
        let db = if bias.track_op() {
            let sums: Vec<f32> = (0..c)
                .into_par_iter()
                .map(|ch| {
                    let total: f64 = (0..n)
                        .map(|i| {
                            let d = &dx[(i * c + ch) * s..(i * c + ch + 1) * s];
                            lane_sum(d.len(), |j| [d[j] as f64])[0]
                        })
                        .sum();
                    total as f32
                })
                .collect();
            Some(Tensor::from_vec(sums, c, bias.device())?)
        } else {
            None
        };
        let dx =
            if x.track_op() { Some(Tensor::from_vec(dx, x.shape(), x.device())?) } else { None };
        Ok((dx, db))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    fn random(shape: &[usize], seed: u64) -> Tensor {
        let n = shape.iter().product();
        let v = crate::rng::normal(&mut crate::rng::stream(seed, "test", 0), n, 0.0, 1.0);
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn flat(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    }

    /// Output, input gradient and bias gradient of `f` against the probe `r`.
    fn run(
        f: fn(&Tensor, &Tensor, Activation) -> Result<Tensor>,
        x: &Tensor,
        b: &Tensor,
        r: &Tensor,
        act: Activation,
    ) -> [Vec<f32>; 3] {
        let (xv, bv) = (Var::from_tensor(x).unwrap(), Var::from_tensor(b).unwrap());
        let y = f(xv.as_tensor(), bv.as_tensor(), act).unwrap();
        let grads = (&y * r).unwrap().sum_all().unwrap().backward().unwrap();
        [flat(&y), flat(grads.get(&xv).unwrap()), flat(grads.get(&bv).unwrap())]
    }

    #[test]
    fn the_fused_op_equals_the_composition() {
        for shape in [&[3, 5, 4, 7][..], &[6, 9], &[2, 3, 5]] {
            let x = random(shape, 1);
            let b = random(&[shape[1]], 2);
            let r = random(shape, 3);
            for act in [Activation::Identity, Activation::Relu, Activation::LeakyRelu] {
                let fused = run(bias_act, &x, &b, &r, act);
                let composite = run(bias_act_composite, &x, &b, &r, act);
                // The output: the same float operations; the gradients: the same up to rounding
                // (the composition's LeakyReLU gradient is g − 0.2g + 0.2g, the bias gradient
                // the same sum in another order).
                assert_eq!(fused[0], composite[0], "{shape:?} {act:?}");
                for (f, c) in
                    fused[1].iter().chain(&fused[2]).zip(composite[1].iter().chain(&composite[2]))
                {
                    assert!(
                        (f - c).abs() <= 1e-5 * (1.0 + c.abs()),
                        "{shape:?} {act:?}: {f} vs {c}"
                    );
                }
            }
        }
    }

    #[test]
    fn tanh_matches_the_composition_in_f64() {
        for shape in [&[3, 5, 4, 7][..], &[6, 9], &[2, 3, 5]] {
            // Inputs of order 2, so that tanh's steep middle and its flat tails are both used.
            let x = (random(shape, 1) * 2.0).unwrap();
            let b = random(&[shape[1]], 2);
            let r = random(shape, 3);
            let fused = run(bias_act, &x, &b, &r, Activation::Tanh);
            let f64s = |t: &Tensor| t.to_dtype(DType::F64).unwrap();
            let (xv, bv) =
                (Var::from_tensor(&f64s(&x)).unwrap(), Var::from_tensor(&f64s(&b)).unwrap());
            let y = bias_act_composite(xv.as_tensor(), bv.as_tensor(), Activation::Tanh).unwrap();
            let grads = (&y * f64s(&r)).unwrap().sum_all().unwrap().backward().unwrap();
            let f = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f64>().unwrap();
            let exact = [f(&y), f(grads.get(&xv).unwrap()), f(grads.get(&bv).unwrap())];
            for (k, (got, want)) in fused.iter().zip(&exact).enumerate() {
                assert_eq!(got.len(), want.len());
                for (&a, &w) in got.iter().zip(want) {
                    assert!(
                        (a as f64 - w).abs() < 2e-6 * (1.0 + w.abs()),
                        "{shape:?} part {k}: {a} vs {w}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_bias_of_the_wrong_size_is_refused() {
        let x = random(&[2, 3, 4], 4);
        assert!(bias_act(&x, &random(&[4], 6), Activation::Tanh).is_err());
    }

    #[test]
    fn inputs_that_take_no_gradient_get_none() {
        let x = random(&[2, 3, 4], 4);
        let b = Var::from_tensor(&random(&[3], 5)).unwrap();
        let grads = bias_act(&x, b.as_tensor(), Activation::LeakyRelu)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        assert!(grads.get(&x).is_none());
        // d/db Σ leaky(x + b) = count of positives + 0.2 · count of the rest, per channel.
        let y = flat(&(x.broadcast_add(&b.as_tensor().reshape((1, 3, 1)).unwrap())).unwrap());
        let want: Vec<f32> = (0..3)
            .map(|ch| {
                (0..2)
                    .flat_map(|i| (0..4).map(move |j| (i * 3 + ch) * 4 + j))
                    .map(|k| if y[k] > 0.0 { 1.0 } else { 0.2 })
                    .sum()
            })
            .collect();
        for (g, w) in flat(grads.get(b.as_tensor()).unwrap()).iter().zip(&want) {
            assert!((g - w).abs() < 1e-6, "{g} vs {w}");
        }
    }
}
