//! [`mask_blend`]: the CDNA generator's compositing (a softmax over mask channels, then each
//! step's mask-weighted sum of the last frame and its K transformations) as one CPU custom op
//! with its backward pass.
//!
//! As candle ops, every step concatenates the copy of the frame with its K transformations
//! ((K + 1)·C values per pixel), multiplies them by the broadcast masks and sums them; with the
//! five passes of the softmax, their backward passes and a zero-filled gradient buffer for
//! each, that traffic was a third of a multi-frame CDNA iteration. Here one sweep per image row
//! does the softmax and the sums, and one more the backward pass. Work is split by image, each
//! computed by one sequential code path, so results do not depend on the thread count. Other
//! devices and dtypes take the composition ([`mask_blend_composite`]), the tests' oracle.

use std::sync::{Arc, Mutex};

use candle_core::{bail, CpuStorage, CustomOp3, DType, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::rows::{data, softmax_rows, softmax_rows_backward, zero, Real, Rows};

const NAME: &str = "mask_blend";

/// The masks `softmax(masks over axis 1)` of `masks` (N, K + 1, T, H, W) blend, at each step t,
/// `last` (N, C, H, W) (mask 0) and the K frames `transformed[:, :, i, t]` (mask i + 1) of
/// `transformed` (N, C, K, T, H, W); returns (N, T, C, H, W):
/// `out[n, t, c] = p[n, 0, t]·last[n, c] + Σ_i p[n, i + 1, t]·transformed[n, c, i, t]`.
pub fn mask_blend(masks: &Tensor, last: &Tensor, transformed: &Tensor) -> Result<Tensor> {
    let g = geometry(masks, last, transformed)?;
    let dtype = masks.dtype();
    let fits = masks.device().is_cpu()
        && matches!(dtype, DType::F32 | DType::F64)
        && last.dtype() == dtype
        && transformed.dtype() == dtype;
    if !fits {
        return mask_blend_composite(masks, last, transformed);
    }
    let op = MaskBlend { g, saved: Arc::default() };
    masks.contiguous()?.apply_op3(&last.contiguous()?, &transformed.contiguous()?, op)
}

/// [`mask_blend`] composed of candle ops (any device and dtype).
pub fn mask_blend_composite(masks: &Tensor, last: &Tensor, transformed: &Tensor) -> Result<Tensor> {
    let g = geometry(masks, last, transformed)?;
    let p = candle_nn::ops::softmax(masks, 1)?;
    let mut steps = Vec::with_capacity(g.t);
    for t in 0..g.t {
        // (N, K + 1, C, H, W): the copy of the frame, then its K transformations.
        let moved = transformed.narrow(3, t, 1)?.squeeze(3)?.transpose(1, 2)?;
        let candidates = Tensor::cat(&[&last.unsqueeze(1)?, &moved], 1)?;
        steps.push(candidates.broadcast_mul(&p.narrow(2, t, 1)?)?.sum(1)?);
    }
    Tensor::stack(&steps, 1)
}

/// The shapes of one call: N images of C channels, Q = K + 1 masks, T steps, H × W.
#[derive(Clone, Copy, Debug)]
struct Geom {
    n: usize,
    c: usize,
    q: usize,
    t: usize,
    h: usize,
    w: usize,
}

impl Geom {
    fn plane(&self) -> usize {
        self.h * self.w
    }
    /// Values per image of the masks, the last frame, the transformed frames and the output.
    fn lens(&self) -> [usize; 4] {
        let (hw, k) = (self.plane(), self.q - 1);
        [self.q * self.t * hw, self.c * hw, self.c * k * self.t * hw, self.t * self.c * hw]
    }
    /// The masks of line `y` at step `t`.
    fn masks_of(&self, t: usize, y: usize) -> Rows {
        let hw = self.plane();
        Rows { n: self.q, offset: t * hw + y * self.w, stride: self.t * hw, w: self.w }
    }
    fn line(&self, plane: usize, y: usize) -> std::ops::Range<usize> {
        let a = plane * self.plane() + y * self.w;
        a..a + self.w
    }
    /// Line `y` of transformation `i` of channel `c` at step `t`.
    fn moved(&self, c: usize, i: usize, t: usize, y: usize) -> std::ops::Range<usize> {
        self.line((c * (self.q - 1) + i) * self.t + t, y)
    }
}

fn geometry(masks: &Tensor, last: &Tensor, transformed: &Tensor) -> Result<Geom> {
    let (n, q, t, h, w) = masks.dims5()?;
    let c = last.dim(1)?;
    if q < 2 || last.dims() != [n, c, h, w] || transformed.dims() != [n, c, q - 1, t, h, w] {
        bail!(
            "{NAME}: masks {:?}, last frame {:?} and transformed frames {:?} do not fit (want (N, K + 1, T, H, W) with K ≥ 1, (N, C, H, W) and (N, C, K, T, H, W))",
            masks.dims(),
            last.dims(),
            transformed.dims()
        );
    }
    Ok(Geom { n, c, q, t, h, w })
}

struct MaskBlend {
    g: Geom,
    /// The masks after the softmax (N, K + 1, T, H, W), for the backward pass.
    saved: Arc<Mutex<Option<CpuStorage>>>,
}

/// One image: the softmax of its masks into `p` and the blended frames into `out`.
fn forward_image<T: Real>(m: &[T], last: &[T], x: &[T], out: &mut [T], p: &mut [T], g: &Geom) {
    p.copy_from_slice(m);
    let mut scratch = Vec::new();
    for t in 0..g.t {
        for y in 0..g.h {
            let rows = g.masks_of(t, y);
            softmax_rows(p, rows, &mut scratch);
            for c in 0..g.c {
                let o = &mut out[g.line(t * g.c + c, y)];
                for ((o, &a), &b) in o.iter_mut().zip(&p[rows.at(0)]).zip(&last[g.line(c, y)]) {
                    *o = a * b;
                }
                for i in 0..g.q - 1 {
                    let src = &x[g.moved(c, i, t, y)];
                    for ((o, &a), &b) in o.iter_mut().zip(&p[rows.at(i + 1)]).zip(src) {
                        *o += a * b;
                    }
                }
            }
        }
    }
}

/// One image's gradients: the masks' `dm`, the transformed frames' `dx` and, when it is
/// wanted, the last frame's `dlast`.
struct Grads<'a, T> {
    dm: &'a mut [T],
    dx: &'a mut [T],
    dlast: Option<&'a mut [T]>,
}

fn backward_image<T: Real>(
    p: &[T],
    last: &[T],
    x: &[T],
    dy: &[T],
    mut out: Grads<'_, T>,
    g: &Geom,
) {
    let w = g.w;
    let mut dp = vec![zero::<T>(); g.q * w];
    let mut dot = Vec::new();
    if let Some(dl) = out.dlast.as_mut() {
        dl.fill(zero());
    }
    for t in 0..g.t {
        for y in 0..g.h {
            let rows = g.masks_of(t, y);
            dp.fill(zero());
            for c in 0..g.c {
                let gy = &dy[g.line(t * g.c + c, y)];
                let (d0, di) = dp.split_at_mut(w);
                for ((d, &a), &b) in d0.iter_mut().zip(gy).zip(&last[g.line(c, y)]) {
                    *d += a * b;
                }
                for i in 0..g.q - 1 {
                    let r = g.moved(c, i, t, y);
                    let d = &mut di[i * w..(i + 1) * w];
                    for ((d, &a), &b) in d.iter_mut().zip(gy).zip(&x[r.clone()]) {
                        *d += a * b;
                    }
                    for ((o, &a), &b) in out.dx[r].iter_mut().zip(&p[rows.at(i + 1)]).zip(gy) {
                        *o = a * b;
                    }
                }
                if let Some(dl) = out.dlast.as_mut() {
                    for ((o, &a), &b) in dl[g.line(c, y)].iter_mut().zip(&p[rows.at(0)]).zip(gy) {
                        *o += a * b;
                    }
                }
            }
            softmax_rows_backward(p, &dp, out.dm, rows, &mut dot).for_each(drop);
        }
    }
}

impl MaskBlend {
    fn forward<T: Real>(&self, m: &[T], last: &[T], x: &[T]) -> (Vec<T>, Vec<T>) {
        let g = &self.g;
        let [ml, ll, xl, ol] = g.lens();
        let mut out = vec![zero::<T>(); g.n * ol];
        let mut p = vec![zero::<T>(); g.n * ml];
        if ml == 0 || ol == 0 {
            return (out, p);
        }
        out.par_chunks_mut(ol)
            .zip(p.par_chunks_mut(ml))
            .zip(m.par_chunks(ml).zip(last.par_chunks(ll)).zip(x.par_chunks(xl)))
            .for_each(|((o, p), ((m, last), x))| forward_image(m, last, x, o, p, g));
        (out, p)
    }

    /// The masks', the last frame's (when `last_grad`) and the transformed frames' gradients.
    fn backward<T: Real>(
        &self,
        p: &[T],
        last: &[T],
        x: &[T],
        dy: &[T],
        last_grad: bool,
    ) -> (Vec<T>, Option<Vec<T>>, Vec<T>) {
        let g = &self.g;
        let [ml, ll, xl, ol] = g.lens();
        let mut dm = vec![zero::<T>(); g.n * ml];
        let mut dx = vec![zero::<T>(); g.n * xl];
        let mut dlast = last_grad.then(|| vec![zero::<T>(); g.n * ll]);
        if ml == 0 || ol == 0 {
            return (dm, dlast, dx);
        }
        let inputs = p.par_chunks(ml).zip(last.par_chunks(ll)).zip(x.par_chunks(xl));
        let inputs = inputs.zip(dy.par_chunks(ol));
        match dlast.as_mut() {
            Some(dlast) => dm
                .par_chunks_mut(ml)
                .zip(dx.par_chunks_mut(xl))
                .zip(dlast.par_chunks_mut(ll))
                .zip(inputs)
                .for_each(|(((dm, dx), dl), (((p, last), x), dy))| {
                    backward_image(p, last, x, dy, Grads { dm, dx, dlast: Some(dl) }, g)
                }),
            None => dm.par_chunks_mut(ml).zip(dx.par_chunks_mut(xl)).zip(inputs).for_each(
                |((dm, dx), (((p, last), x), dy))| {
                    backward_image(p, last, x, dy, Grads { dm, dx, dlast: None }, g)
                },
            ),
        }
        (dm, dlast, dx)
    }
}

type Three = (Option<Tensor>, Option<Tensor>, Option<Tensor>);

impl CustomOp3 for MaskBlend {
    fn name(&self) -> &'static str {
        "mask-blend"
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
        let (out, p) = match s1 {
            CpuStorage::F32(_) => {
                let (m, l, x) = (data(s1, l1, NAME)?, data(s2, l2, NAME)?, data(s3, l3, NAME)?);
                let (o, p) = self.forward::<f32>(m, l, x);
                (CpuStorage::F32(o), CpuStorage::F32(p))
            }
            CpuStorage::F64(_) => {
                let (m, l, x) = (data(s1, l1, NAME)?, data(s2, l2, NAME)?, data(s3, l3, NAME)?);
                let (o, p) = self.forward::<f64>(m, l, x);
                (CpuStorage::F64(o), CpuStorage::F64(p))
            }
            _ => bail!("{NAME}: f32 or f64 only (this is a bug in pipeline)"),
        };
        *self.saved.lock().expect("mask-blend masks lock") = Some(p);
        let g = &self.g;
        Ok((out, Shape::from((g.n, g.t, g.c, g.h, g.w))))
    }

    fn bwd(
        &self,
        masks: &Tensor,
        last: &Tensor,
        transformed: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<Three> {
        let saved = self.saved.lock().expect("mask-blend masks lock");
        let Some(p) = saved.as_ref() else {
            bail!("{NAME}: backward before forward (this is a bug in pipeline)")
        };
        let args = [masks, last, transformed];
        match p {
            CpuStorage::F32(p) => self.bwd_typed(args, p, grad_res),
            CpuStorage::F64(p) => self.bwd_typed(args, p, grad_res),
            _ => bail!("{NAME}: f32 or f64 only (this is a bug in pipeline)"),
        }
    }
}

impl MaskBlend {
    /// The backward pass in `T`: the gradients of the arguments that take one.
    fn bwd_typed<T: Real>(&self, args: [&Tensor; 3], p: &[T], grad: &Tensor) -> Result<Three> {
        let [masks, last, transformed] = args;
        let (dm, dl, dx) = train::cpu::with_slice(last, |l: &[T]| {
            train::cpu::with_slice(transformed, |x: &[T]| {
                train::cpu::with_slice(grad, |dy: &[T]| self.backward(p, l, x, dy, last.track_op()))
            })
        })???;
        let dev = masks.device();
        let dm =
            if masks.track_op() { Some(Tensor::from_vec(dm, masks.shape(), dev)?) } else { None };
        let dl = match dl {
            Some(dl) => Some(Tensor::from_vec(dl, last.shape(), dev)?),
            None => None,
        };
        let dx = if transformed.track_op() {
            Some(Tensor::from_vec(dx, transformed.shape(), dev)?)
        } else {
            None
        };
        Ok((dm, dl, dx))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// A deterministic pseudo-random tensor in [−scale, scale).
    fn values(shape: &[usize], salt: u64, scale: f64) -> Tensor {
        let n: usize = shape.iter().product();
        let v: Vec<f64> = (0..n as u64)
            .map(|i| {
                let x = (i + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt.wrapping_mul(0xD1B5);
                let x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
                (((x >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0) * scale
            })
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn flat(t: &Tensor) -> Vec<f64> {
        t.to_dtype(DType::F64).unwrap().flatten_all().unwrap().to_vec1::<f64>().unwrap()
    }

    type Blend = fn(&Tensor, &Tensor, &Tensor) -> Result<Tensor>;

    /// Output and the gradients of masks, last frame and transformed frames of Σ f(…)·probe.
    fn run(f: Blend, inputs: [&Tensor; 4], dtype: DType) -> Vec<Vec<f64>> {
        let [m, l, x, probe] = inputs.map(|t| t.to_dtype(dtype).unwrap());
        let vars = [&m, &l, &x].map(|t| Var::from_tensor(t).unwrap());
        let y = f(vars[0].as_tensor(), vars[1].as_tensor(), vars[2].as_tensor()).unwrap();
        let grads = (&y * &probe).unwrap().sum_all().unwrap().backward().unwrap();
        let mut out = vec![flat(&y)];
        out.extend(vars.iter().map(|v| flat(grads.get(v.as_tensor()).unwrap())));
        out
    }

    fn inputs(n: usize, c: usize, k: usize, t: usize, h: usize, w: usize) -> [Tensor; 4] {
        [
            values(&[n, k + 1, t, h, w], 1, 3.0),
            values(&[n, c, h, w], 2, 1.0),
            values(&[n, c, k, t, h, w], 3, 1.0),
            values(&[n, t, c, h, w], 4, 1.0),
        ]
    }

    #[test]
    fn the_fused_op_equals_the_composition_in_value_and_gradients() {
        for (n, c, k, t, h, w) in [(2, 3, 4, 3, 5, 6), (1, 1, 1, 1, 2, 3), (3, 2, 2, 4, 1, 7)] {
            let ins = inputs(n, c, k, t, h, w);
            let refs = [&ins[0], &ins[1], &ins[2], &ins[3]];
            for (dtype, tol) in [(DType::F64, 1e-12), (DType::F32, 2e-5)] {
                let fused = run(mask_blend, refs, dtype);
                let composite = run(mask_blend_composite, refs, dtype);
                for (i, (a, b)) in fused.iter().zip(&composite).enumerate() {
                    assert_eq!(a.len(), b.len());
                    for (j, (x, y)) in a.iter().zip(b).enumerate() {
                        assert!(
                            (x - y).abs() <= tol * (1.0 + y.abs()),
                            "{:?} {dtype:?} result {i}[{j}]: {x} vs {y}",
                            (n, c, k, t, h, w)
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let [m, l, x, probe] = inputs(2, 2, 3, 2, 3, 4);
        let f = |v: &[Tensor]| {
            (mask_blend(&v[0], &v[1], &v[2]).unwrap() * &probe).unwrap().sum_all().unwrap()
        };
        train::gradcheck::check_gradients(&[m, l, x], &f, 9, 1e-6);
    }

    #[test]
    fn inputs_that_take_no_gradient_get_none_and_threads_do_not_matter() {
        let [m, l, x, probe] = inputs(5, 3, 4, 2, 6, 5).map(|t| t.to_dtype(DType::F32).unwrap());
        let (m, x) = (Var::from_tensor(&m).unwrap(), Var::from_tensor(&x).unwrap());
        let go = || {
            let y = mask_blend(m.as_tensor(), &l, x.as_tensor()).unwrap();
            let grads = (&y * &probe).unwrap().sum_all().unwrap().backward().unwrap();
            assert!(grads.get(&l).is_none());
            let g = |v: &Var| flat(grads.get(v.as_tensor()).unwrap());
            (flat(&y), g(&m), g(&x))
        };
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        let one = pool(1).install(go);
        assert!(one == pool(3).install(go), "1 and 3 threads differ");
        // A convex combination of values in [−1, 1].
        assert!(one.0.iter().all(|v| v.abs() <= 1.0 + 1e-6));
    }

    #[test]
    fn misshapen_arguments_are_refused() {
        let [m, l, x, _] = inputs(1, 3, 2, 2, 4, 4);
        assert!(mask_blend(&m.narrow(1, 0, 2).unwrap(), &l, &x).is_err());
        assert!(mask_blend(&m, &l.narrow(1, 0, 2).unwrap(), &x).is_err());
        assert!(mask_blend(&m, &l, &x.narrow(3, 0, 1).unwrap()).is_err());
        // No transformed frames (K = 0): refused, the CDNA generator has at least one kernel.
        let x0 = Tensor::zeros((1, 3, 0, 2, 4, 4), DType::F64, &Device::Cpu).unwrap();
        assert!(mask_blend(&m.narrow(1, 0, 1).unwrap(), &l, &x0).is_err());
    }
}
