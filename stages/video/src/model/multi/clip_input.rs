//! The discriminator's input volume as one CPU custom op: the six frames on the time axis and
//! each frame's state-action tiled over it on the channels, (N, 3 + 10, 6, H, W).
//!
//! As candle ops it is a concatenation of the frames, a transpose, a broadcast of the
//! state-actions and a concatenation of the two strided views (an element-by-element strided
//! copy); the backward pass of that chain hands the future frames their gradient through a
//! zero-filled buffer per op and a strided add. It runs three times per iteration on the
//! largest tensors of the multi-frame GANs. Here the forward pass is one copy per plane and
//! the backward pass one copy for the frames' gradients (the state-actions', when they take
//! one, are per-plane sums in a fixed order). [`input_composite`] is the oracle of the tests
//! and the path of other devices and dtypes.

use candle_core::{bail, CpuStorage, CustomOp3, DType, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// The input (N, 3 + S, Tc + Tf, H, W) of the context frames `context` (N, Tc, 3, H, W), the
/// `future` frames (N, Tf, 3, H, W) and the per-frame values `sa` (N, Tc + Tf, S): channels
/// 0…2 the frames in time order, channel 3 + j the value `sa[n, f, j]` over all of frame f.
pub(super) fn input(context: &Tensor, future: &Tensor, sa: &Tensor) -> Result<Tensor> {
    let g = geometry(context, future, sa)?;
    let f32s = [context, future, sa].iter().all(|t| t.dtype() == DType::F32);
    if !context.device().is_cpu() || !f32s {
        return input_composite(context, future, sa);
    }
    context.contiguous()?.apply_op3(&future.contiguous()?, &sa.contiguous()?, ClipInput { g })
}

/// [`input`] composed of candle ops (any device and dtype).
pub(super) fn input_composite(context: &Tensor, future: &Tensor, sa: &Tensor) -> Result<Tensor> {
    let g = geometry(context, future, sa)?;
    let video = Tensor::cat(&[context, future], 1)?.transpose(1, 2)?;
    let sa = sa.transpose(1, 2)?.reshape((g.n, g.s, g.frames(), 1, 1))?;
    let sa = sa.broadcast_as((g.n, g.s, g.frames(), g.h, g.w))?;
    Tensor::cat(&[video, sa], 1)?.contiguous()
}

/// N clips of `tc` context and `tf` future frames of 3 × H × W, S values per frame.
#[derive(Clone, Copy, Debug)]
struct Geom {
    n: usize,
    tc: usize,
    tf: usize,
    s: usize,
    h: usize,
    w: usize,
}

impl Geom {
    fn frames(&self) -> usize {
        self.tc + self.tf
    }
    fn plane(&self) -> usize {
        self.h * self.w
    }
    /// Values of one clip's input volume.
    fn clip_len(&self) -> usize {
        (3 + self.s) * self.frames() * self.plane()
    }
}

fn geometry(context: &Tensor, future: &Tensor, sa: &Tensor) -> Result<Geom> {
    let (n, tc, c, h, w) = context.dims5()?;
    let (fnn, tf, fc, fh, fw) = future.dims5()?;
    let (sn, st, s) = sa.dims3()?;
    if c != 3 || (fnn, fc, fh, fw) != (n, 3, h, w) || (sn, st) != (n, tc + tf) {
        bail!(
            "discriminator input: context {:?}, future {:?} and state-actions {:?} do not fit",
            context.dims(),
            future.dims(),
            sa.dims()
        );
    }
    Ok(Geom { n, tc, tf, s, h, w })
}

struct ClipInput {
    g: Geom,
}

fn slice<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    train::cpu::slice(s, l)
}

impl CustomOp3 for ClipInput {
    fn name(&self) -> &'static str {
        "discriminator-input"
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
        let (ctx, fut, sa) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let g = self.g;
        let (hw, frames) = (g.plane(), g.frames());
        let mut out = vec![0f32; g.n * g.clip_len()];
        if hw > 0 {
            // Plane (c, f) of clip n: a frame's channel or a state-action value.
            out.par_chunks_mut(hw).enumerate().for_each(|(i, plane)| {
                let (n, c, f) = (i / ((3 + g.s) * frames), i / frames % (3 + g.s), i % frames);
                if c < 3 {
                    let src = if f < g.tc {
                        &ctx[((n * g.tc + f) * 3 + c) * hw..][..hw]
                    } else {
                        &fut[((n * g.tf + f - g.tc) * 3 + c) * hw..][..hw]
                    };
                    plane.copy_from_slice(src);
                } else {
                    plane.fill(sa[(n * frames + f) * g.s + c - 3]);
                }
            });
        }
        Ok((CpuStorage::F32(out), Shape::from((g.n, 3 + g.s, frames, g.h, g.w))))
    }

    fn bwd(
        &self,
        context: &Tensor,
        future: &Tensor,
        sa: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let g = self.g;
        let (hw, frames) = (g.plane(), g.frames());
        let dev = context.device();
        // The frame planes of clip n, frames `f0..f0 + t`, back in (N, t, 3, H, W).
        let frames_of = |dy: &[f32], f0: usize, t: usize| -> Vec<f32> {
            let mut out = vec![0f32; g.n * t * 3 * hw];
            if hw > 0 {
                out.par_chunks_mut(hw).enumerate().for_each(|(i, plane)| {
                    let (n, f, c) = (i / (t * 3), i / 3 % t, i % 3);
                    plane
                        .copy_from_slice(&dy[((n * (3 + g.s) + c) * frames + f0 + f) * hw..][..hw]);
                });
            }
            out
        };
        train::cpu::with_slice(grad, |dy: &[f32]| -> Result<_> {
            let dc = if context.track_op() {
                Some(Tensor::from_vec(frames_of(dy, 0, g.tc), context.shape(), dev)?)
            } else {
                None
            };
            let df = if future.track_op() {
                Some(Tensor::from_vec(frames_of(dy, g.tc, g.tf), future.shape(), dev)?)
            } else {
                None
            };
            let ds = if sa.track_op() {
                let sums: Vec<f32> = (0..g.n * frames * g.s)
                    .into_par_iter()
                    .map(|i| {
                        let (n, f, j) = (i / (frames * g.s), i / g.s % frames, i % g.s);
                        let plane = &dy[((n * (3 + g.s) + 3 + j) * frames + f) * hw..][..hw];
                        plane.iter().map(|&v| v as f64).sum::<f64>() as f32
                    })
                    .collect();
                Some(Tensor::from_vec(sums, sa.shape(), dev)?)
            } else {
                None
            };
            Ok((dc, df, ds))
        })?
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn values(shape: &[usize], salt: u64) -> Tensor {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n as u64)
            .map(|i| {
                let x = (i + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt.wrapping_mul(0xD1B5);
                ((x.wrapping_mul(0xBF58_476D_1CE4_E5B9) >> 40) as f32 / (1u64 << 24) as f32) - 0.5
            })
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn flat(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    }

    type Build = fn(&Tensor, &Tensor, &Tensor) -> Result<Tensor>;

    /// The input and the gradients of context, future and state-actions of Σ input·probe.
    fn run(f: Build, ins: &[Tensor; 4]) -> Vec<Vec<f32>> {
        let vars = [&ins[0], &ins[1], &ins[2]].map(|t| Var::from_tensor(t).unwrap());
        let y = f(vars[0].as_tensor(), vars[1].as_tensor(), vars[2].as_tensor()).unwrap();
        let grads = (&y * &ins[3]).unwrap().sum_all().unwrap().backward().unwrap();
        let mut out = vec![flat(&y)];
        out.extend(vars.iter().map(|v| flat(grads.get(v.as_tensor()).unwrap())));
        out
    }

    #[test]
    fn the_fused_op_equals_the_composition_in_value_and_gradients() {
        let (n, tc, tf, s, h, w) = (2, 2, 3, 4, 5, 6);
        let ins = [
            values(&[n, tc, 3, h, w], 1),
            values(&[n, tf, 3, h, w], 2),
            values(&[n, tc + tf, s], 3),
            values(&[n, 3 + s, tc + tf, h, w], 4),
        ];
        let fused = run(input, &ins);
        let composite = run(input_composite, &ins);
        // Copies are exact; the state-action gradients are sums over 30 values in another order.
        assert_eq!(fused[..3], composite[..3]);
        for (a, b) in fused[3].iter().zip(&composite[3]) {
            assert!((a - b).abs() <= 1e-5, "{a} vs {b}");
        }
        // Data that takes no gradient gets none.
        let y = input(&ins[0], &Var::from_tensor(&ins[1]).unwrap(), &ins[2]).unwrap();
        let grads = y.sum_all().unwrap().backward().unwrap();
        assert!(grads.get(&ins[0]).is_none() && grads.get(&ins[2]).is_none());
    }

    #[test]
    fn misshapen_arguments_are_refused() {
        let ctx = values(&[1, 2, 3, 4, 4], 1);
        let fut = values(&[1, 4, 3, 4, 4], 2);
        assert!(input(&ctx, &fut, &values(&[1, 5, 10], 3)).is_err());
        assert!(input(&ctx, &fut.narrow(3, 0, 3).unwrap(), &values(&[1, 6, 10], 3)).is_err());
        assert!(input(&ctx, &fut, &values(&[1, 6, 10], 3)).is_ok());
    }
}
