//! [`dna_softmax`]: the DNA transform fused with the bias and the softmax over its taps that
//! the DNA generators end in, as one CPU custom op with its backward pass.
//!
//! As candle ops, `dna(frame, softmax(logits + bias))` stacks the k² shifted frames
//! (k²·C values per pixel), multiplies them by the broadcast weights and sums over the taps;
//! the softmax is five more passes over the logits, and the backward pass doubles all of it
//! with a zero-filled gradient buffer per op: at the single-frame model's 16 × 25 × 64 × 64
//! logits that traffic was a third of an iteration. Here the forward pass is one sweep per image
//! row (the softmax of the row's taps, then the expectation against an edge-padded copy of the
//! frame); the backward pass another (the weights' gradient through the softmax, the bias
//! gradient as per-image sums added in image order, and the frame's gradient, when it takes
//! one, scattered into the padded copy and folded back onto the edges). Work is split by
//! image, each computed by one sequential code path, so results do not depend on the thread
//! count. Other devices and dtypes take the composition ([`dna_softmax_composite`]), which is
//! also the oracle of the tests.

use std::sync::{Arc, Mutex};

use candle_core::{bail, CpuStorage, CustomOp3, DType, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::rows::{data, softmax_rows, softmax_rows_backward, zero, Real, Rows};
use super::{dna, same_padding};

/// `dna(frame, softmax(logits + bias over the taps), k)`: `frame` (N, C, H, W), `logits`
/// (N, k², H, W) and `bias` (k²), the bias added to every pixel's tap logits before the
/// softmax over the tap axis; returns (N, C, H, W) (see [`dna`] for the taps' order and the
/// edge replication).
pub fn dna_softmax(frame: &Tensor, logits: &Tensor, bias: &Tensor, k: usize) -> Result<Tensor> {
    let (n, _, h, w) = logits.dims4()?;
    let y = dna_softmax_steps(frame, &logits.reshape((n, k * k, 1, h, w))?, bias, k)?;
    y.squeeze(1)
}

/// [`dna_softmax`] for S steps at once: `logits` (N, k², S, H, W) give step s the weights
/// `softmax(logits[:, :, s] + bias)` on the same `frame` (N, C, H, W); returns (N, S, C, H, W).
pub fn dna_softmax_steps(
    frame: &Tensor,
    logits: &Tensor,
    bias: &Tensor,
    k: usize,
) -> Result<Tensor> {
    let g = geometry(frame, logits, bias, k)?;
    let dtype = frame.dtype();
    let fits = frame.device().is_cpu()
        && matches!(dtype, DType::F32 | DType::F64)
        && logits.dtype() == dtype
        && bias.dtype() == dtype;
    if !fits {
        return dna_softmax_steps_composite(frame, logits, bias, k);
    }
    let op = DnaSoftmax { g, saved: Arc::default() };
    frame.contiguous()?.apply_op3(&logits.contiguous()?, &bias.contiguous()?, op)
}

/// [`dna_softmax`] composed of candle ops (any device and dtype).
pub fn dna_softmax_composite(
    frame: &Tensor,
    logits: &Tensor,
    bias: &Tensor,
    k: usize,
) -> Result<Tensor> {
    let z = logits.broadcast_add(&bias.reshape((1, k * k, 1, 1))?)?;
    dna(frame, &candle_nn::ops::softmax(&z, 1)?, k)
}

/// [`dna_softmax_steps`] composed of candle ops (any device and dtype).
pub fn dna_softmax_steps_composite(
    frame: &Tensor,
    logits: &Tensor,
    bias: &Tensor,
    k: usize,
) -> Result<Tensor> {
    let steps = logits.dim(2)?;
    let z = logits.broadcast_add(&bias.reshape((1, k * k, 1, 1, 1))?)?;
    let weights = candle_nn::ops::softmax(&z, 1)?;
    let out = (0..steps)
        .map(|s| dna(frame, &weights.narrow(2, s, 1)?.squeeze(2)?, k))
        .collect::<Result<Vec<_>>>()?;
    Tensor::stack(&out, 1)
}

/// The shapes of one call: N images of C channels, S steps, H × W, k × k taps.
#[derive(Clone, Copy, Debug)]
struct Geom {
    n: usize,
    c: usize,
    s: usize,
    h: usize,
    w: usize,
    k: usize,
}

impl Geom {
    fn taps(&self) -> usize {
        self.k * self.k
    }
    fn plane(&self) -> usize {
        self.h * self.w
    }
    /// Sides of the edge-padded frame.
    fn padded(&self) -> (usize, usize) {
        (self.h + self.k - 1, self.w + self.k - 1)
    }
    /// Values per image of the frame (and of one step of the output) and of the logits.
    fn lens(&self) -> (usize, usize) {
        (self.c * self.plane(), self.taps() * self.s * self.plane())
    }
    /// The taps of line `y` of step `s` in an image's logits.
    fn taps_of(&self, s: usize, y: usize) -> Rows {
        let hw = self.plane();
        Rows { n: self.taps(), offset: s * hw + y * self.w, stride: self.s * hw, w: self.w }
    }
    /// Line `y` of channel `ch` at step `s` in an image's output.
    fn out_line(&self, s: usize, ch: usize, y: usize) -> std::ops::Range<usize> {
        let a = ((s * self.c + ch) * self.h + y) * self.w;
        a..a + self.w
    }
}

fn geometry(frame: &Tensor, logits: &Tensor, bias: &Tensor, k: usize) -> Result<Geom> {
    let (n, c, h, w) = frame.dims4()?;
    let s = if logits.rank() == 5 { logits.dim(2)? } else { 0 };
    if k == 0 || logits.dims() != [n, k * k, s, h, w] || bias.dims() != [k * k] {
        bail!(
            "dna_softmax: logits {:?} and bias {:?} do not fit a frame {:?} and k = {k} (want ({n}, {}, S, {h}, {w}) and [{}])",
            logits.dims(),
            bias.dims(),
            frame.dims(),
            k * k,
            k * k
        );
    }
    Ok(Geom { n, c, s, h, w, k })
}

struct DnaSoftmax {
    g: Geom,
    /// The softmax weights (N, k², S, H, W) of the forward pass, for the backward pass.
    saved: Arc<Mutex<Option<CpuStorage>>>,
}

/// Channel `src` (h × w) edge-padded into `dst` (ph × pw): `lo` before and the rest after.
fn pad<T: Real>(src: &[T], dst: &mut [T], g: &Geom) {
    let (lo, _) = same_padding(g.k);
    let (ph, pw) = g.padded();
    for py in 0..ph {
        let sy = py.saturating_sub(lo).min(g.h - 1);
        let row = &src[sy * g.w..(sy + 1) * g.w];
        let out = &mut dst[py * pw..(py + 1) * pw];
        out[..lo].fill(row[0]);
        out[lo..lo + g.w].copy_from_slice(row);
        out[lo + g.w..].fill(row[g.w - 1]);
    }
}

/// The adjoint of [`pad`]: adds the padded gradient `src` (ph × pw) into channel `dst` (h × w),
/// the padding onto the edge pixels it replicates.
fn fold<T: Real>(src: &[T], dst: &mut [T], g: &Geom) {
    let (lo, _) = same_padding(g.k);
    let (ph, pw) = g.padded();
    for py in 0..ph {
        let sy = py.saturating_sub(lo).min(g.h - 1);
        let row = &src[py * pw..(py + 1) * pw];
        let out = &mut dst[sy * g.w..(sy + 1) * g.w];
        for (o, &v) in out.iter_mut().zip(&row[lo..lo + g.w]) {
            *o += v;
        }
        for &v in &row[..lo] {
            out[0] += v;
        }
        for &v in &row[lo + g.w..] {
            out[g.w - 1] += v;
        }
    }
}

/// The image `f` (C, H, W) edge-padded, channel after channel.
fn padded_image<T: Real>(f: &[T], g: &Geom) -> Vec<T> {
    let (ph, pw) = g.padded();
    let hw = g.plane();
    let mut padded = vec![zero::<T>(); g.c * ph * pw];
    for (ch, dst) in padded.chunks_exact_mut(ph * pw).enumerate() {
        pad(&f[ch * hw..(ch + 1) * hw], dst, g);
    }
    padded
}

/// One image: its output `out` (S, C, H, W) and softmax weights `p` (k², S, H, W).
fn forward_image<T: Real>(f: &[T], l: &[T], bias: &[T], out: &mut [T], p: &mut [T], g: &Geom) {
    let (ph, pw) = g.padded();
    let (w, k) = (g.w, g.k);
    let padded = padded_image(f, g);
    let mut scratch = Vec::new();
    for s in 0..g.s {
        for y in 0..g.h {
            let taps = g.taps_of(s, y);
            for (t, &b) in bias.iter().enumerate() {
                for (pv, &lv) in p[taps.at(t)].iter_mut().zip(&l[taps.at(t)]) {
                    *pv = lv + b;
                }
            }
            softmax_rows(p, taps, &mut scratch);
            for ch in 0..g.c {
                let o = &mut out[g.out_line(s, ch, y)];
                o.fill(zero());
                for i in 0..k {
                    let prow = &padded[ch * ph * pw + (y + i) * pw..];
                    for j in 0..k {
                        let wt = &p[taps.at(i * k + j)];
                        for ((o, &a), &b) in o.iter_mut().zip(wt).zip(&prow[j..j + w]) {
                            *o += a * b;
                        }
                    }
                }
            }
        }
    }
}

/// One image's gradients: the logits' `dl` (k², S, H, W) and, when it is wanted, the frame's
/// `df` (C, H, W).
struct Grads<'a, T> {
    dl: &'a mut [T],
    df: Option<&'a mut [T]>,
}

/// One image's backward pass; returns the bias gradient's sums over the image (f64 per tap).
fn backward_image<T: Real>(f: &[T], p: &[T], dy: &[T], out: Grads<'_, T>, g: &Geom) -> Vec<f64> {
    let (ph, pw) = g.padded();
    let (w, k, taps) = (g.w, g.k, g.taps());
    let padded = padded_image(f, g);
    let mut dpad = out.df.as_ref().map(|_| vec![zero::<T>(); g.c * ph * pw]);
    let mut dp = vec![zero::<T>(); taps * w];
    let mut dot = Vec::new();
    let mut db = vec![0f64; taps];
    for s in 0..g.s {
        for y in 0..g.h {
            let rows = g.taps_of(s, y);
            // The gradient in each tap's weight: Σ_c dy · the shifted frame.
            dp.fill(zero());
            for ch in 0..g.c {
                let gy = &dy[g.out_line(s, ch, y)];
                for i in 0..k {
                    let prow = &padded[ch * ph * pw + (y + i) * pw..];
                    for j in 0..k {
                        let d = &mut dp[(i * k + j) * w..(i * k + j + 1) * w];
                        for ((d, &a), &b) in d.iter_mut().zip(gy).zip(&prow[j..j + w]) {
                            *d += a * b;
                        }
                    }
                }
            }
            for (acc, sum) in
                db.iter_mut().zip(softmax_rows_backward(p, &dp, out.dl, rows, &mut dot))
            {
                *acc += sum;
            }
            // The frame's gradient, into the padded copy: p_t · dy at every tap's source pixel.
            if let Some(dpad) = dpad.as_mut() {
                for ch in 0..g.c {
                    let gy = &dy[g.out_line(s, ch, y)];
                    for i in 0..k {
                        let drow = &mut dpad[ch * ph * pw + (y + i) * pw..];
                        for j in 0..k {
                            let pt = &p[rows.at(i * k + j)];
                            for ((d, &a), &b) in drow[j..j + w].iter_mut().zip(pt).zip(gy) {
                                *d += a * b;
                            }
                        }
                    }
                }
            }
        }
    }
    if let (Some(dpad), Some(df)) = (dpad, out.df) {
        let hw = g.plane();
        df.fill(zero());
        for (ch, src) in dpad.chunks_exact(ph * pw).enumerate() {
            fold(src, &mut df[ch * hw..(ch + 1) * hw], g);
        }
    }
    db
}

impl DnaSoftmax {
    fn forward<T: Real>(&self, f: &[T], l: &[T], bias: &[T]) -> (Vec<T>, Vec<T>) {
        let g = &self.g;
        let (fl, ll) = g.lens();
        let mut out = vec![zero::<T>(); g.n * g.s * fl];
        let mut p = vec![zero::<T>(); g.n * ll];
        if fl == 0 || ll == 0 {
            return (out, p);
        }
        out.par_chunks_mut(g.s * fl)
            .zip(p.par_chunks_mut(ll))
            .zip(f.par_chunks(fl).zip(l.par_chunks(ll)))
            .for_each(|((o, p), (f, l))| forward_image(f, l, bias, o, p, g));
        (out, p)
    }

    /// The logits', the frame's (when `frame_grad`) and the bias's gradients.
    fn backward<T: Real>(
        &self,
        f: &[T],
        p: &[T],
        dy: &[T],
        frame_grad: bool,
    ) -> (Vec<T>, Option<Vec<T>>, Vec<T>) {
        let g = &self.g;
        let (fl, ll) = g.lens();
        let mut dl = vec![zero::<T>(); g.n * ll];
        let mut df = frame_grad.then(|| vec![zero::<T>(); g.n * fl]);
        if fl == 0 || ll == 0 {
            return (dl, df, vec![zero::<T>(); g.taps()]);
        }
        let inputs = f.par_chunks(fl).zip(p.par_chunks(ll)).zip(dy.par_chunks(g.s * fl));
        let sums: Vec<Vec<f64>> = match df.as_mut() {
            Some(df) => dl
                .par_chunks_mut(ll)
                .zip(df.par_chunks_mut(fl))
                .zip(inputs)
                .map(|((dl, df), ((f, p), dy))| {
                    backward_image(f, p, dy, Grads { dl, df: Some(df) }, g)
                })
                .collect(),
            None => dl
                .par_chunks_mut(ll)
                .zip(inputs)
                .map(|(dl, ((f, p), dy))| backward_image(f, p, dy, Grads { dl, df: None }, g))
                .collect(),
        };
        // Per-image sums added in image order: the same whatever the thread count.
        let mut db = vec![0f64; g.taps()];
        for s in &sums {
            for (a, &b) in db.iter_mut().zip(s) {
                *a += b;
            }
        }
        (dl, df, db.into_iter().map(T::from_f64).collect())
    }
}

const NAME: &str = "dna_softmax";

impl CustomOp3 for DnaSoftmax {
    fn name(&self) -> &'static str {
        "dna-softmax"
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
                let (f, l, b) = (data(s1, l1, NAME)?, data(s2, l2, NAME)?, data(s3, l3, NAME)?);
                let (o, p) = self.forward::<f32>(f, l, b);
                (CpuStorage::F32(o), CpuStorage::F32(p))
            }
            CpuStorage::F64(_) => {
                let (f, l, b) = (data(s1, l1, NAME)?, data(s2, l2, NAME)?, data(s3, l3, NAME)?);
                let (o, p) = self.forward::<f64>(f, l, b);
                (CpuStorage::F64(o), CpuStorage::F64(p))
            }
            _ => bail!("{NAME}: f32 or f64 only (this is a bug in pipeline)"),
        };
        *self.saved.lock().expect("dna-softmax weights lock") = Some(p);
        let g = &self.g;
        Ok((out, Shape::from((g.n, g.s, g.c, g.h, g.w))))
    }

    fn bwd(
        &self,
        frame: &Tensor,
        logits: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<Three> {
        let saved = self.saved.lock().expect("dna-softmax weights lock");
        let Some(p) = saved.as_ref() else {
            bail!("{NAME}: backward before forward (this is a bug in pipeline)")
        };
        let wants = [frame.track_op(), logits.track_op(), bias.track_op()];
        match p {
            CpuStorage::F32(p) => self.bwd_typed(frame, logits, bias, p, grad_res, wants),
            CpuStorage::F64(p) => self.bwd_typed(frame, logits, bias, p, grad_res, wants),
            _ => bail!("{NAME}: f32 or f64 only (this is a bug in pipeline)"),
        }
    }
}

type Three = (Option<Tensor>, Option<Tensor>, Option<Tensor>);

impl DnaSoftmax {
    /// The backward pass in `T`: the gradients of the arguments that `wants` (frame, logits,
    /// bias) asks for.
    fn bwd_typed<T: Real>(
        &self,
        frame: &Tensor,
        logits: &Tensor,
        bias: &Tensor,
        p: &[T],
        grad: &Tensor,
        wants: [bool; 3],
    ) -> Result<Three> {
        let (dl, df, db) = train::cpu::with_slice(frame, |f: &[T]| {
            train::cpu::with_slice(grad, |dy: &[T]| self.backward(f, p, dy, wants[0]))
        })??;
        let dev = frame.device();
        let df = match df {
            Some(df) => Some(Tensor::from_vec(df, frame.shape(), dev)?),
            None => None,
        };
        let dl = if wants[1] { Some(Tensor::from_vec(dl, logits.shape(), dev)?) } else { None };
        let db = if wants[2] { Some(Tensor::from_vec(db, bias.shape(), dev)?) } else { None };
        Ok((df, dl, db))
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

    type Fused = fn(&Tensor, &Tensor, &Tensor, usize) -> Result<Tensor>;

    /// Output and the gradients of frame, logits and bias of Σ f(…)·probe, in `dtype`.
    fn run(f: Fused, inputs: [&Tensor; 4], k: usize, dtype: DType) -> Vec<Vec<f64>> {
        let [frame, logits, bias, probe] = inputs.map(|t| t.to_dtype(dtype).unwrap());
        let vars = [&frame, &logits, &bias].map(|t| Var::from_tensor(t).unwrap());
        let y = f(vars[0].as_tensor(), vars[1].as_tensor(), vars[2].as_tensor(), k).unwrap();
        let grads = (&y * &probe).unwrap().sum_all().unwrap().backward().unwrap();
        let mut out = vec![flat(&y)];
        out.extend(vars.iter().map(|v| flat(grads.get(v.as_tensor()).unwrap())));
        out
    }

    fn close(a: &[f64], b: &[f64], tol: f64, what: &str) {
        assert_eq!(a.len(), b.len(), "{what}");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= tol * (1.0 + y.abs()), "{what}[{i}]: {x} vs {y}");
        }
    }

    #[test]
    fn the_fused_op_equals_the_composition_in_value_and_gradients() {
        // Odd and even windows, a window wider than the frame, one channel.
        for (k, dims) in
            [(5, [2, 3, 7, 6]), (6, [1, 2, 5, 8]), (3, [3, 1, 2, 2]), (1, [1, 2, 3, 3])]
        {
            let [n, c, h, w] = dims;
            let frame = values(&dims, 1, 1.0);
            let logits = values(&[n, k * k, h, w], 2, 3.0);
            let bias = values(&[k * k], 3, 1.0);
            let probe = values(&[n, c, h, w], 4, 1.0);
            let inputs = [&frame, &logits, &bias, &probe];
            for (dtype, tol) in [(DType::F64, 1e-12), (DType::F32, 2e-5)] {
                let fused = run(dna_softmax, inputs, k, dtype);
                let composite = run(dna_softmax_composite, inputs, k, dtype);
                for (i, what) in ["output", "frame gradient", "logits gradient", "bias gradient"]
                    .into_iter()
                    .enumerate()
                {
                    close(&fused[i], &composite[i], tol, &format!("k {k} {dtype:?} {what}"));
                }
            }
        }
    }

    #[test]
    fn several_steps_equal_the_composition_in_value_and_gradients() {
        let (k, [n, c, s, h, w]) = (4, [2, 3, 3, 5, 6]);
        let frame = values(&[n, c, h, w], 21, 1.0);
        let logits = values(&[n, k * k, s, h, w], 22, 3.0);
        let bias = values(&[k * k], 23, 1.0);
        let probe = values(&[n, s, c, h, w], 24, 1.0);
        let inputs = [&frame, &logits, &bias, &probe];
        let fused = run(dna_softmax_steps, inputs, k, DType::F64);
        let composite = run(dna_softmax_steps_composite, inputs, k, DType::F64);
        for (i, (a, b)) in fused.iter().zip(&composite).enumerate() {
            close(a, b, 1e-12, &format!("steps, result {i}"));
        }
        // Step s is the one-step op on the logits of step s.
        let one =
            dna_softmax(&frame, &logits.narrow(2, 1, 1).unwrap().squeeze(2).unwrap(), &bias, k);
        let step = dna_softmax_steps(&frame, &logits, &bias, k).unwrap();
        assert_eq!(flat(&one.unwrap()), flat(&step.narrow(1, 1, 1).unwrap()));
    }

    #[test]
    fn gradients_match_finite_differences() {
        let probe = values(&[2, 2, 5, 6], 9, 1.0);
        let f = |t: &[Tensor]| (dna_softmax(&t[0], &t[1], &t[2], 3).unwrap() * &probe).unwrap();
        let f = |t: &[Tensor]| f(t).sum_all().unwrap();
        let inputs =
            [values(&[2, 2, 5, 6], 7, 1.0), values(&[2, 9, 5, 6], 8, 2.0), values(&[9], 10, 1.0)];
        train::gradcheck::check_gradients(&inputs, &f, 9, 1e-6);
    }

    #[test]
    fn inputs_that_take_no_gradient_get_none_and_threads_do_not_matter() {
        let frame = values(&[4, 3, 9, 7], 11, 1.0).to_dtype(DType::F32).unwrap();
        let logits =
            Var::from_tensor(&values(&[4, 25, 9, 7], 12, 2.0).to_dtype(DType::F32).unwrap())
                .unwrap();
        let bias = values(&[25], 13, 1.0).to_dtype(DType::F32).unwrap();
        let probe = values(&[4, 3, 9, 7], 14, 1.0).to_dtype(DType::F32).unwrap();
        let go = || {
            let y = dna_softmax(&frame, logits.as_tensor(), &bias, 5).unwrap();
            let grads = (&y * &probe).unwrap().sum_all().unwrap().backward().unwrap();
            assert!(grads.get(&frame).is_none() && grads.get(&bias).is_none());
            (flat(&y), flat(grads.get(logits.as_tensor()).unwrap()))
        };
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        let one = pool(1).install(go);
        assert!(one == pool(3).install(go), "1 and 3 threads differ");
        // Every output is a convex combination of its 5×5 window: within [−1, 1].
        assert!(one.0.iter().all(|v| v.abs() <= 1.0 + 1e-6));
    }

    #[test]
    fn misshapen_arguments_are_refused() {
        let frame = values(&[1, 3, 4, 4], 1, 1.0);
        let logits = values(&[1, 9, 4, 4], 2, 1.0);
        assert!(dna_softmax(&frame, &logits, &values(&[9], 3, 1.0), 2).is_err());
        assert!(dna_softmax(&frame, &logits, &values(&[8], 3, 1.0), 3).is_err());
        assert!(dna_softmax(&frame, &logits.narrow(3, 0, 3).unwrap(), &values(&[9], 3, 1.0), 3)
            .is_err());
    }
}
