//! The statistics of `compare`, each defined as SciPy computes it (the tests hold SciPy's
//! numbers for fixed inputs):
//! - [`welch`]: `scipy.stats.ttest_ind(a, b, equal_var=False)`, two-sided;
//! - [`mann_whitney`]: `scipy.stats.mannwhitneyu(a, b, alternative='two-sided')` with its
//!   default `method='auto'`: the exact distribution of U when either sample has at most 8
//!   values and there are no ties, else the normal approximation with tie correction and
//!   continuity correction;
//! - [`sign_test`]: `scipy.stats.binomtest(k, n, 0.5).pvalue`;
//! - [`bootstrap_interval`]: the percentile interval of the mean over resamples drawn with
//!   replacement, the indices from blake3 of (seed, resample, draw) so that an independent
//!   implementation can reproduce them (`tools/compare_fixtures.py`), the quantiles as numpy's
//!   default (`linear`) computes them.

use statrs::distribution::{ContinuousCDF, Normal, StudentsT};

/// Count, mean and sample standard deviation (divisor n − 1; NaN for n < 2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Moments {
    pub n: usize,
    pub mean: f64,
    pub std: f64,
}

impl Moments {
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = if n < 2 {
            f64::NAN
        } else {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        };
        Self { n, mean, std }
    }
}

/// Welch's unequal-variance t-test of mean(a) − mean(b).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Welch {
    pub t: f64,
    pub df: f64,
    /// Two-sided.
    pub p: f64,
    /// The standard error of the difference of means.
    pub se: f64,
}

/// `None` when either sample has fewer than two values or both have zero variance.
pub fn welch(a: &[f64], b: &[f64]) -> Option<Welch> {
    let (ma, mb) = (Moments::of(a), Moments::of(b));
    if ma.n < 2 || mb.n < 2 {
        return None;
    }
    let (va, vb) = (ma.std.powi(2) / ma.n as f64, mb.std.powi(2) / mb.n as f64);
    let se = (va + vb).sqrt();
    if se == 0.0 || !se.is_finite() {
        return None;
    }
    let t = (ma.mean - mb.mean) / se;
    let df = (va + vb).powi(2) / (va.powi(2) / (ma.n - 1) as f64 + vb.powi(2) / (mb.n - 1) as f64);
    let p = 2.0 * student_sf(t.abs(), df);
    Some(Welch { t, df, p: p.min(1.0), se })
}

/// P(T > t) for Student's t with `df` degrees of freedom.
fn student_sf(t: f64, df: f64) -> f64 {
    match StudentsT::new(0.0, 1.0, df) {
        Ok(d) => d.sf(t),
        Err(_) => f64::NAN,
    }
}

/// The two-sided `q`-quantile of Student's t (e.g. 0.975 for a 95% interval).
pub fn student_quantile(q: f64, df: f64) -> f64 {
    match StudentsT::new(0.0, 1.0, df) {
        Ok(d) => d.inverse_cdf(q),
        Err(_) => f64::NAN,
    }
}

/// The Mann–Whitney U test.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MannWhitney {
    /// U of the first sample: its rank sum minus n₁(n₁ + 1)/2.
    pub u: f64,
    /// Two-sided.
    pub p: f64,
    /// Whether the exact distribution was used.
    pub exact: bool,
}

/// `None` when either sample is empty.
pub fn mann_whitney(a: &[f64], b: &[f64]) -> Option<MannWhitney> {
    let (n1, n2) = (a.len(), b.len());
    if n1 == 0 || n2 == 0 {
        return None;
    }
    let mut all: Vec<(f64, bool)> =
        a.iter().map(|&v| (v, true)).chain(b.iter().map(|&v| (v, false))).collect();
    all.sort_by(|x, y| x.0.total_cmp(&y.0));
    // Average ranks (1-based) over runs of ties; the tie term Σ(t³ − t).
    let mut r1 = 0.0;
    let mut tie_term = 0.0;
    let mut ties = false;
    let mut i = 0;
    while i < all.len() {
        let mut j = i;
        while j + 1 < all.len() && all[j + 1].0 == all[i].0 {
            j += 1;
        }
        let rank = (i + j) as f64 / 2.0 + 1.0;
        let t = (j - i + 1) as f64;
        if t > 1.0 {
            ties = true;
            tie_term += t * t * t - t;
        }
        r1 += rank * all[i..=j].iter().filter(|x| x.1).count() as f64;
        i = j + 1;
    }
    let (f1, f2) = (n1 as f64, n2 as f64);
    let u1 = r1 - f1 * (f1 + 1.0) / 2.0;
    let u = u1.max(f1 * f2 - u1);
    // scipy's `auto`: exact unless both samples exceed 8 values or there are ties.
    let exact = !(ties || n1 > 8 && n2 > 8);
    let p = if exact {
        2.0 * exact_sf(u.round() as usize, n1, n2)
    } else {
        let n = f1 + f2;
        let s = (f1 * f2 / 12.0 * ((n + 1.0) - tie_term / (n * (n - 1.0)))).sqrt();
        let z = (u - f1 * f2 / 2.0 - 0.5) / s;
        let normal = Normal::new(0.0, 1.0).ok()?;
        2.0 * normal.sf(z)
    };
    Some(MannWhitney { u: u1, p: p.clamp(0.0, 1.0), exact })
}

/// P(U ≥ k) under the null for samples of sizes `m` and `n` without ties: the number of
/// arrangements with each U, by the recurrence f(u; m, n) = f(u − n; m − 1, n) + f(u; m, n − 1).
fn exact_sf(k: usize, m: usize, n: usize) -> f64 {
    let max = m * n;
    // counts[j][u] for the current m' and every n' ≤ n.
    let mut prev: Vec<Vec<f64>> = (0..=n).map(|_| vec![1.0]).collect(); // m' = 0: one way, U = 0
    for mm in 1..=m {
        let mut cur: Vec<Vec<f64>> = vec![vec![1.0]]; // n' = 0: one way, U = 0
        for nn in 1..=n {
            let size = mm * nn + 1;
            let mut f = vec![0.0; size];
            for (u, slot) in f.iter_mut().enumerate() {
                let a = if u >= nn { prev[nn].get(u - nn).copied().unwrap_or(0.0) } else { 0.0 };
                let b = cur[nn - 1].get(u).copied().unwrap_or(0.0);
                *slot = a + b;
            }
            cur.push(f);
        }
        prev = cur;
    }
    let f = &prev[n];
    let total: f64 = f.iter().sum();
    let tail: f64 =
        f.iter().enumerate().filter(|(u, _)| *u >= k && *u <= max).map(|(_, c)| c).sum();
    tail / total
}

/// Two-sided binomial test of `k` successes in `n` trials against p = ½.
pub fn sign_test(k: usize, n: usize) -> f64 {
    if n == 0 {
        return 1.0;
    }
    // With p = ½ the distribution is symmetric: P(X ≤ min(k, n − k)) doubled, at most 1.
    let low = k.min(n - k);
    let mut coef = 1.0_f64; // C(n, 0)
    let mut tail = 0.0;
    for i in 0..=low {
        if i > 0 {
            coef *= (n - i + 1) as f64 / i as f64;
        }
        tail += coef;
    }
    (2.0 * tail / 2f64.powi(n as i32)).min(1.0)
}

/// The percentile interval of the mean of `values` over `resamples` bootstrap resamples at
/// `level` (e.g. 0.95).
pub fn bootstrap_interval(values: &[f64], resamples: usize, seed: u64, level: f64) -> (f64, f64) {
    let r = values.len();
    let mut means: Vec<f64> = (0..resamples)
        .map(|b| {
            let sum: f64 = (0..r).map(|i| values[bootstrap_index(seed, b, i, r)]).sum();
            sum / r as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    let alpha = (1.0 - level) / 2.0;
    (quantile(&means, alpha), quantile(&means, 1.0 - alpha))
}

/// Draw `i` of resample `b`: the first 8 bytes (little-endian) of
/// blake3(`seed` ‖ `b` ‖ `i`, each as 8 little-endian bytes) modulo `r`.
pub fn bootstrap_index(seed: u64, b: usize, i: usize, r: usize) -> usize {
    let mut input = [0u8; 24];
    input[..8].copy_from_slice(&seed.to_le_bytes());
    input[8..16].copy_from_slice(&(b as u64).to_le_bytes());
    input[16..].copy_from_slice(&(i as u64).to_le_bytes());
    let h = blake3::hash(&input);
    let mut first = [0u8; 8];
    first.copy_from_slice(&h.as_bytes()[..8]);
    (u64::from_le_bytes(first) % r as u64) as usize
}

/// numpy's default quantile of sorted data: linear interpolation at position q·(n − 1).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let t = pos - lo as f64;
    let (a, b) = (sorted[lo], sorted[hi]);
    // numpy's `_lerp`, which interpolates from the nearer end.
    if t >= 0.5 {
        b - (b - a) * (1.0 - t)
    } else {
        a + (b - a) * t
    }
}
