//! A per-channel bias added to an (N, C, …) tensor, then tanh: the generator's output layer.
//!
//! As candle ops this is a broadcast add and a tanh (libm's, a call per element), each a pass
//! over the (N, 6, S, S) output, and their backward as many more with the bias gradient a
//! strided sum. On the CPU in f32 it is one custom op instead: one vectorized pass forward
//! ([`crate::nn::math::tanh_f32`]); backward, one pass for the input gradient `dy·(1 − y²)` and
//! a per-channel sum (each channel summed in a fixed order, in f64, so independent of the thread
//! count) for the bias gradient. Other devices and dtypes use the composition
//! ([`bias_tanh_composite`]), which is also the oracle of the tests.

use candle_core::{CpuStorage, CustomOp2, DType, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::nn::math::tanh_f32;

/// `tanh(x + bias)` with `bias` (C) broadcast over the channel axis 1 of `x` (N, C, …).
pub fn bias_tanh(x: &Tensor, bias: &Tensor) -> Result<Tensor> {
    if !x.device().is_cpu() || x.dtype() != DType::F32 || x.rank() < 2 {
        return bias_tanh_composite(x, bias);
    }
    x.contiguous()?.apply_op2(bias, BiasTanh)
}

/// [`bias_tanh`] composed of candle ops (any device and dtype).
pub fn bias_tanh_composite(x: &Tensor, bias: &Tensor) -> Result<Tensor> {
    let mut shape = vec![1; x.rank()];
    shape[1] = bias.elem_count();
    x.broadcast_add(&bias.reshape(shape)?)?.tanh()
}

struct BiasTanh;

/// (N, C, the product of the rest) of a shape of rank ≥ 2.
fn ncs(dims: &[usize]) -> (usize, usize, usize) {
    (dims[0], dims[1], dims[2..].iter().product())
}

impl CustomOp2 for BiasTanh {
    fn name(&self) -> &'static str {
        "bias-tanh"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x: &[f32] = train::cpu::slice(s1, l1)?;
        let bias: &[f32] = train::cpu::slice(s2, l2)?;
        let (_, c, s) = ncs(l1.dims());
        if bias.len() != c {
            candle_core::bail!("bias-tanh: a bias of {} for {c} channels", bias.len());
        }
        let mut y = vec![0f32; x.len()];
        let sample = (c * s).max(1);
        y.par_chunks_mut(sample).zip(x.par_chunks(sample)).for_each(|(out, inp)| {
            for ((o, i), &b) in out.chunks_mut(s.max(1)).zip(inp.chunks(s.max(1))).zip(bias) {
                for (o, &v) in o.iter_mut().zip(i) {
                    *o = tanh_f32(v + b);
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
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (n, c, s) = ncs(x.dims());
        let dx = train::cpu::with_slice(res, |y: &[f32]| {
            train::cpu::with_slice(grad, |dy: &[f32]| {
                let mut dx = vec![0f32; y.len()];
                let sample = (c * s).max(1);
                dx.par_chunks_mut(sample)
                    .zip(y.par_chunks(sample))
                    .zip(dy.par_chunks(sample))
                    .for_each(|((o, y), dy)| {
                        for ((o, &y), &g) in o.iter_mut().zip(y).zip(dy) {
                            *o = g * (1.0 - y * y);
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
                        .flat_map(|i| &dx[(i * c + ch) * s..(i * c + ch + 1) * s])
                        .map(|&v| v as f64)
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

    use crate::testing::normal;

    /// Output, input gradient and bias gradient of `f` against the probe `r`, as f64.
    fn run(
        f: fn(&Tensor, &Tensor) -> Result<Tensor>,
        x: &Tensor,
        b: &Tensor,
        r: &Tensor,
    ) -> [Vec<f64>; 3] {
        let (xv, bv) = (Var::from_tensor(x).unwrap(), Var::from_tensor(b).unwrap());
        let y = f(xv.as_tensor(), bv.as_tensor()).unwrap();
        let grads = (&y * r).unwrap().sum_all().unwrap().backward().unwrap();
        let flat = |t: &Tensor| {
            t.to_dtype(DType::F64).unwrap().flatten_all().unwrap().to_vec1::<f64>().unwrap()
        };
        [flat(&y), flat(grads.get(&xv).unwrap()), flat(grads.get(&bv).unwrap())]
    }

    #[test]
    fn the_fused_op_matches_the_composition_in_f64() {
        for shape in [&[3, 5, 4, 7][..], &[6, 9], &[2, 3, 5]] {
            // Inputs of order 2, so that both of tanh's branches and its flat tails are used.
            let x = (normal(shape, 1) * 2.0).unwrap();
            let b = normal(&[shape[1]], 2);
            let r = normal(shape, 3);
            let fused = run(bias_tanh, &x, &b, &r);
            let f64s = |t: &Tensor| t.to_dtype(DType::F64).unwrap();
            let exact = run(bias_tanh_composite, &f64s(&x), &f64s(&b), &f64s(&r));
            for (k, (f, e)) in fused.iter().zip(&exact).enumerate() {
                assert_eq!(f.len(), e.len());
                for (a, b) in f.iter().zip(e) {
                    assert!(
                        (a - b).abs() < 2e-6 * (1.0 + b.abs()),
                        "{shape:?} part {k}: {a} vs {b}"
                    );
                }
            }
        }
    }

    #[test]
    fn inputs_that_take_no_gradient_get_none() {
        let x = normal(&[2, 3, 4], 4);
        let b = Var::from_tensor(&normal(&[3], 5)).unwrap();
        let grads = bias_tanh(&x, b.as_tensor()).unwrap().sum_all().unwrap().backward().unwrap();
        assert!(grads.get(&x).is_none());
        assert!(grads.get(b.as_tensor()).is_some());
        assert!(bias_tanh(&x, &normal(&[4], 6)).is_err());
    }
}
