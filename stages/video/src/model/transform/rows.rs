//! What the fused transform ops share: their float types, argument access and the softmax
//! across rows of a planar tensor (every pixel's taps or masks lie one plane apart).

use candle_core::{bail, CpuStorage, Layout, Result, WithDType};

/// The float types of the fused kernels.
pub(super) trait Real: WithDType {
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

/// Zero in `T`.
pub(super) fn zero<T: Real>() -> T {
    T::from_f64(0.0)
}

/// The contiguous data of a custom op's argument.
pub(super) fn data<'a, T: WithDType>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [T]> {
    let all = s.as_slice::<T>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&all[a..b]),
        None => bail!("{op}: arguments must be contiguous (this is a bug in pipeline)"),
    }
}

/// Rows `offset + i·stride .. + w` of a buffer, `i` in `0..n`: the values of one image row
/// for each of `n` channels.
#[derive(Clone, Copy, Debug)]
pub(super) struct Rows {
    pub n: usize,
    pub offset: usize,
    pub stride: usize,
    pub w: usize,
}

impl Rows {
    pub fn at(&self, i: usize) -> std::ops::Range<usize> {
        let a = self.offset + i * self.stride;
        a..a + self.w
    }
}

/// In place, the softmax across the rows `r` of `x` (for every column, over the `r.n` rows):
/// `exp(x − max) / Σ exp(x − max)`, the sum in row order (as candle's softmax over an axis).
/// `scratch` is resized to 2·`r.w`.
pub(super) fn softmax_rows<T: Real>(x: &mut [T], r: Rows, scratch: &mut Vec<T>) {
    scratch.clear();
    scratch.resize(2 * r.w, zero());
    let (max, sum) = scratch.split_at_mut(r.w);
    max.fill(T::from_f64(f64::NEG_INFINITY));
    for i in 0..r.n {
        for (m, &v) in max.iter_mut().zip(&x[r.at(i)]) {
            if v > *m {
                *m = v;
            }
        }
    }
    for i in 0..r.n {
        for ((v, s), &m) in x[r.at(i)].iter_mut().zip(sum.iter_mut()).zip(max.iter()) {
            *v = (*v - m).exp();
            *s += *v;
        }
    }
    for i in 0..r.n {
        for (v, &s) in x[r.at(i)].iter_mut().zip(sum.iter()) {
            *v /= s;
        }
    }
}

/// The softmax's backward pass across the rows `r`: from its output `p` and the gradient in
/// it, `dp` (`r.n` rows of `r.w`, contiguous), writes `dz = p (dp − Σ p·dp)` into the rows `r`
/// of `dz` and returns each row's sum of `dz` in f64 (for a bias gradient). `dot` is scratch.
pub(super) fn softmax_rows_backward<T: Real>(
    p: &[T],
    dp: &[T],
    dz: &mut [T],
    r: Rows,
    dot: &mut Vec<T>,
) -> impl Iterator<Item = f64> {
    dot.clear();
    dot.resize(r.w, zero());
    for i in 0..r.n {
        for ((s, &a), &b) in dot.iter_mut().zip(&p[r.at(i)]).zip(&dp[i * r.w..(i + 1) * r.w]) {
            *s += a * b;
        }
    }
    let mut sums = Vec::with_capacity(r.n);
    for i in 0..r.n {
        let mut sum = 0f64;
        let rows = dz[r.at(i)].iter_mut().zip(&p[r.at(i)]).zip(&dp[i * r.w..(i + 1) * r.w]);
        for (((o, &a), &b), &s) in rows.zip(dot.iter()) {
            *o = a * (b - s);
            sum += o.to_f64();
        }
        sums.push(sum);
    }
    sums.into_iter()
}
