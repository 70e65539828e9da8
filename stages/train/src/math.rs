//! `exp` and `tanh` in f32 without branches or calls, so that the loops of the fused kernels
//! that use them vectorize (libm's are a call per element, and Rust's baseline x86-64 target
//! has no vector versions). Each is within a few ulp of the exact value, and NaN stays NaN.

/// `eˣ` in f32 within about 2 ulp (Cephes' `expf`: x = n·ln 2 + r with |r| ≤ ln 2 / 2, a degree-6
/// polynomial in r, times 2ⁿ built from its bits), without branches so that loops over it
/// vectorize: libm's `expf` is a call per element (three quarters of the attention's softmax).
/// Arguments are clamped to [−87, 88] (so e⁻⁸⁷ ≈ 1.6e−38 stands for anything smaller); NaN stays
/// NaN.
#[inline]
pub fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 in two parts, the first exact in few bits, so that n·LN2_HI is exact.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // 1.5·2²³: adding and subtracting it rounds to the nearest integer.
    const ROUND: f32 = 12_582_912.0;
    // Two selects rather than `clamp` or `max`/`min`, which would turn NaN into a bound.
    let x = if x < -87.0 { -87.0 } else { x };
    let x = if x > 88.0 { 88.0 } else { x };
    // t's low mantissa bits hold n + 2²² (t is in [2²³, 2²⁴)): 2ⁿ from integer operations on
    // its bits, which vectorize where a float-to-int conversion does not.
    let t = x * LOG2E + ROUND;
    let n = t - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.987_569_1e-4;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let y = p * (r * r) + r + 1.0;
    y * f32::from_bits(t.to_bits().wrapping_sub(ROUND.to_bits() - 127) << 23)
}

/// `tanh x` in f32 within about 3 ulp (Cephes' `tanhf`): an odd polynomial for |x| < 0.625,
/// `1 − 2/(e²ˣ + 1)` with the sign of x beyond (both computed, one selected).
#[inline]
pub fn tanh_f32(x: f32) -> f32 {
    let z = x * x;
    let p = -5.704_988_7e-3;
    let p = p * z + 2.063_909e-2;
    let p = p * z - 5.373_971_6e-2;
    let p = p * z + 1.333_144_2e-1;
    let p = p * z - 3.333_328e-1;
    let small = p * z * x + x;
    let a = x.abs();
    let large = (1.0 - 2.0 / (exp_f32(2.0 * a) + 1.0)).copysign(x);
    if a < 0.625 {
        small
    } else {
        large
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The largest error of `f` against `exact` over `n` points of [lo, hi], in ulp of the
    /// exact value.
    fn worst_ulp(f: fn(f32) -> f32, exact: fn(f64) -> f64, (lo, hi): (f32, f32), n: usize) -> f64 {
        (0..=n)
            .map(|i| {
                let x = lo + (hi - lo) * i as f32 / n as f32;
                let want = exact(x as f64);
                (f(x) as f64 - want).abs()
                    / (want.abs().max(f32::MIN_POSITIVE as f64) * f32::EPSILON as f64)
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn the_f32_exponential_is_within_two_ulp() {
        assert!(worst_ulp(exp_f32, f64::exp, (-87.0, 88.0), 200_000) < 2.0);
        assert_eq!(exp_f32(0.0), 1.0);
        assert!(exp_f32(f32::NAN).is_nan());
        assert!(exp_f32(-1e4) < 1e-37 && exp_f32(-1e4) >= 0.0);
        assert!(exp_f32(1e4).is_finite());
    }

    #[test]
    fn the_f32_tanh_is_within_three_ulp() {
        assert!(worst_ulp(tanh_f32, f64::tanh, (-10.0, 10.0), 200_000) < 3.0);
        assert!(worst_ulp(tanh_f32, f64::tanh, (-1e-3, 1e-3), 10_000) < 3.0);
        assert_eq!(tanh_f32(0.0), 0.0);
        assert_eq!(tanh_f32(100.0), 1.0);
        assert_eq!(tanh_f32(-100.0), -1.0);
        assert!(tanh_f32(f32::NAN).is_nan());
    }
}
