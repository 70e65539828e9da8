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

use candle_core::{bail, CpuStorage, CustomOp3, DType, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

use super::{dna, same_padding};

/// `dna(frame, softmax(logits + bias over the taps), k)`: `frame` (N, C, H, W), `logits`
/// (N, k², H, W) and `bias` (k²), the bias added to every pixel's tap logits before the
/// softmax over the tap axis; returns (N, C, H, W) (see [`dna`] for the taps' order and the
/// edge replication).
pub fn dna_softmax(frame: &Tensor, logits: &Tensor, bias: &Tensor, k: usize) -> Result<Tensor> {
    let g = geometry(frame, logits, bias, k)?;
    let dtype = frame.dtype();
    let fits = frame.device().is_cpu()
        && matches!(dtype, DType::F32 | DType::F64)
        && logits.dtype() == dtype
        && bias.dtype() == dtype;
    if !fits {
        return dna_softmax_composite(frame, logits, bias, k);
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

/// The shapes of one call.
#[derive(Clone, Copy, Debug)]
struct Geom {
    n: usize,
    c: usize,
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
}

fn geometry(frame: &Tensor, logits: &Tensor, bias: &Tensor, k: usize) -> Result<Geom> {
    let (n, c, h, w) = frame.dims4()?;
    if k == 0 || logits.dims() != [n, k * k, h, w] || bias.dims() != [k * k] {
        bail!(
            "dna_softmax: logits {:?} and bias {:?} do not fit a frame {:?} and k = {k} (want {:?} and [{}])",
            logits.dims(),
            bias.dims(),
            frame.dims(),
            (n, k * k, h, w),
            k * k
        );
    }
    Ok(Geom { n, c, h, w, k })
}

/// Zero of the kernel's float type.
fn zero<T: Real>() -> T {
    T::from_f64(0.0)
}

/// The float types of the kernel.
trait Real: WithDType {
    fn exp(self) -> Self;
}

impl Real for f32 {
    fn exp(self) -> Self {
        f32::exp(self)
    }
}

impl Real for f64 {
    fn exp(self) -> Self {
        f64::exp(self)
    }
}

struct DnaSoftmax {
    g: Geom,
    /// The softmax weights (N, k², H, W) of the forward pass, for the backward pass.
    saved: Arc<Mutex<Option<CpuStorage>>>,
}

/// The contiguous data of an argument.
fn data<'a, T: WithDType>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [T]> {
    let all = s.as_slice::<T>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&all[a..b]),
        None => bail!("dna_softmax: arguments must be contiguous (this is a bug in pipeline)"),
    }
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

/// The softmax over the taps of row `y` of one image: `p[t·hw + y·w + x]` from the logits
/// `l` plus the bias, `s` a row of scratch.
fn softmax_row<T: Real>(l: &[T], bias: &[T], p: &mut [T], s: &mut [T], y: usize, g: &Geom) {
    let (hw, w) = (g.plane(), g.w);
    let row = |t: usize| t * hw + y * w..t * hw + (y + 1) * w;
    s.fill(T::from_f64(f64::NEG_INFINITY));
    for (t, &b) in bias.iter().enumerate() {
        let r = row(t);
        for ((pv, &lv), m) in p[r.clone()].iter_mut().zip(&l[r]).zip(s.iter_mut()) {
            *pv = lv + b;
            if *pv > *m {
                *m = *pv;
            }
        }
    }
    // The row's maxima, then the exponentials' sums in the same scratch, one after the other.
    let maxima: Vec<T> = s.to_vec();
    s.fill(zero::<T>());
    for t in 0..g.taps() {
        for ((pv, sum), &m) in p[row(t)].iter_mut().zip(s.iter_mut()).zip(&maxima) {
            *pv = (*pv - m).exp();
            *sum += *pv;
        }
    }
    for t in 0..g.taps() {
        for (pv, &sum) in p[row(t)].iter_mut().zip(s.iter()) {
            *pv /= sum;
        }
    }
}

/// One image: its output `out` (C, H, W) and softmax weights `p` (k², H, W).
fn forward_image<T: Real>(f: &[T], l: &[T], bias: &[T], out: &mut [T], p: &mut [T], g: &Geom) {
    let (ph, pw) = g.padded();
    let (hw, w, k) = (g.plane(), g.w, g.k);
    let mut padded = vec![zero::<T>(); g.c * ph * pw];
    for ch in 0..g.c {
        pad(&f[ch * hw..(ch + 1) * hw], &mut padded[ch * ph * pw..(ch + 1) * ph * pw], g);
    }
    let mut s = vec![zero::<T>(); w];
    for y in 0..g.h {
        softmax_row(l, bias, p, &mut s, y, g);
        for ch in 0..g.c {
            let o = &mut out[ch * hw + y * w..ch * hw + (y + 1) * w];
            o.fill(zero::<T>());
            for i in 0..k {
                let prow = &padded[ch * ph * pw + (y + i) * pw..];
                for j in 0..k {
                    let t = i * k + j;
                    let wt = &p[t * hw + y * w..t * hw + (y + 1) * w];
                    for ((o, &a), &b) in o.iter_mut().zip(wt).zip(&prow[j..j + w]) {
                        *o += a * b;
                    }
                }
            }
        }
    }
}

/// One image's backward pass: the logits' gradient `dl` (k², H, W), the frame's `df` (C, H, W)
/// when it is wanted, and the bias gradient's sum over the image (f64 per tap).
struct Grads<'a, T> {
    dl: &'a mut [T],
    df: Option<&'a mut [T]>,
}

fn backward_image<T: Real>(f: &[T], p: &[T], dy: &[T], out: Grads<'_, T>, g: &Geom) -> Vec<f64> {
    let (ph, pw) = g.padded();
    let (hw, w, k, taps) = (g.plane(), g.w, g.k, g.taps());
    let mut padded = vec![zero::<T>(); g.c * ph * pw];
    for ch in 0..g.c {
        pad(&f[ch * hw..(ch + 1) * hw], &mut padded[ch * ph * pw..(ch + 1) * ph * pw], g);
    }
    let mut dpad = out.df.as_ref().map(|_| vec![zero::<T>(); g.c * ph * pw]);
    let mut dp = vec![zero::<T>(); taps * w];
    let mut dot = vec![zero::<T>(); w];
    let mut db = vec![0f64; taps];
    for y in 0..g.h {
        // The gradient in each tap's weight: Σ_c dy · the shifted frame.
        dp.fill(zero::<T>());
        for ch in 0..g.c {
            let gy = &dy[ch * hw + y * w..ch * hw + (y + 1) * w];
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
        // Through the softmax: dz_t = p_t (dp_t − Σ_s p_s dp_s).
        dot.fill(zero::<T>());
        for t in 0..taps {
            let pt = &p[t * hw + y * w..t * hw + (y + 1) * w];
            for ((s, &a), &b) in dot.iter_mut().zip(pt).zip(&dp[t * w..(t + 1) * w]) {
                *s += a * b;
            }
        }
        for (t, dbt) in db.iter_mut().enumerate() {
            let r = t * hw + y * w..t * hw + (y + 1) * w;
            let mut sum = 0f64;
            for (((o, &a), &b), &s) in
                out.dl[r.clone()].iter_mut().zip(&p[r]).zip(&dp[t * w..(t + 1) * w]).zip(&dot)
            {
                *o = a * (b - s);
                sum += o.to_f64();
            }
            *dbt += sum;
        }
        // The frame's gradient, into the padded copy: p_t · dy at every tap's source pixel.
        if let Some(dpad) = dpad.as_mut() {
            for ch in 0..g.c {
                let gy = &dy[ch * hw + y * w..ch * hw + (y + 1) * w];
                for i in 0..k {
                    let drow = &mut dpad[ch * ph * pw + (y + i) * pw..];
                    for j in 0..k {
                        let t = i * k + j;
                        let pt = &p[t * hw + y * w..t * hw + (y + 1) * w];
                        for ((d, &a), &b) in drow[j..j + w].iter_mut().zip(pt).zip(gy) {
                            *d += a * b;
                        }
                    }
                }
            }
        }
    }
    if let (Some(dpad), Some(df)) = (dpad, out.df) {
        df.fill(zero::<T>());
        for ch in 0..g.c {
            fold(&dpad[ch * ph * pw..(ch + 1) * ph * pw], &mut df[ch * hw..(ch + 1) * hw], g);
        }
    }
    db
}

impl DnaSoftmax {
    fn forward<T: Real>(&self, f: &[T], l: &[T], bias: &[T]) -> (Vec<T>, Vec<T>) {
        let g = &self.g;
        let (fl, ll) = (g.c * g.plane(), g.taps() * g.plane());
        let mut out = vec![zero::<T>(); g.n * fl];
        let mut p = vec![zero::<T>(); g.n * ll];
        if fl == 0 || ll == 0 {
            return (out, p);
        }
        out.par_chunks_mut(fl)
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
        let (fl, ll) = (g.c * g.plane(), g.taps() * g.plane());
        let mut dl = vec![zero::<T>(); g.n * ll];
        let mut df = frame_grad.then(|| vec![zero::<T>(); g.n * fl]);
        if fl == 0 || ll == 0 {
            return (dl, df, vec![zero::<T>(); g.taps()]);
        }
        let inputs = f.par_chunks(fl).zip(p.par_chunks(ll)).zip(dy.par_chunks(fl));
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
        let mut db = vec![0f64; g.taps()];
        for s in &sums {
            for (a, &b) in db.iter_mut().zip(s) {
                *a += b;
            }
        }
        (dl, df, db.into_iter().map(T::from_f64).collect())
    }
}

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
                let (o, p) = self.forward::<f32>(data(s1, l1)?, data(s2, l2)?, data(s3, l3)?);
                (CpuStorage::F32(o), CpuStorage::F32(p))
            }
            CpuStorage::F64(_) => {
                let (o, p) = self.forward::<f64>(data(s1, l1)?, data(s2, l2)?, data(s3, l3)?);
                (CpuStorage::F64(o), CpuStorage::F64(p))
            }
            _ => bail!("dna_softmax: f32 or f64 only (this is a bug in pipeline)"),
        };
        *self.saved.lock().expect("dna-softmax weights lock") = Some(p);
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        frame: &Tensor,
        logits: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let saved = self.saved.lock().expect("dna-softmax weights lock");
        let Some(p) = saved.as_ref() else {
            bail!("dna_softmax: backward before forward (this is a bug in pipeline)")
        };
        let wants = [frame.track_op(), logits.track_op(), bias.track_op()];
        match p {
            CpuStorage::F32(p) => self.bwd_typed(frame, logits, bias, p, grad_res, wants),
            CpuStorage::F64(p) => self.bwd_typed(frame, logits, bias, p, grad_res, wants),
            _ => bail!("dna_softmax: f32 or f64 only (this is a bug in pipeline)"),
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
