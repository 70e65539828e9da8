//! vol2col and col2vol on blocks of the col matrix, through phase volumes.
//!
//! The col matrix of one sample has `cin · k³` rows, ordered `(ci, kd, kh, kw)` like the weight,
//! and one column per voxel `(od, oh, ow)` of the small side:
//! `col[(ci,kd,kh,kw), (od,oh,ow)] = x[ci, od·s−p+kd, oh·s−p+kh, ow·s−p+kw]` (zero in the
//! padding). The kernels never build it whole: a [`Block`] is a range of rows times a slab of
//! whole `od` planes, small enough to stay in the L2 cache next to the GEMM that consumes it.
//!
//! A strided gather with a border test per element is slow, so both maps go through the *phase
//! volumes* of one input channel: along each axis, tap `t` reads input `s·(o + σ) + φ` with
//! `t − p = s·σ + φ` and `0 ≤ φ < s`, so the phase volume `P_φ[j] = x[s·j + φ]` (zero outside the
//! input, `j` from `σ_min` to `n − 1 + σ_max`) turns every col row into a shifted window of one
//! phase volume: runs of `ow_n` contiguous values, no tests, no strides. Building the `s³` phase
//! volumes of a channel costs one strided pass over it; every tap then copies contiguous runs.
//! col2vol is the adjoint: it adds runs into zeroed phase volumes and scatters them back.

use super::Elem;
use crate::geom::Geometry;
use std::ops::Range;

/// A block of the col matrix: rows `rows` and the columns of the `od` planes `planes`.
#[derive(Clone, Debug)]
pub(crate) struct Block {
    pub rows: Range<usize>,
    pub planes: Range<usize>,
}

/// The phase decomposition of one axis: the shift range of the taps and the padded length.
#[derive(Clone, Copy, Debug)]
struct Axis {
    /// Input length along the axis.
    len: usize,
    /// Smallest shift `σ` of any tap (≤ 0).
    sigma_min: isize,
    /// Length of a phase volume along the axis for `n` outputs: `n + σ_max − σ_min`.
    extra: usize,
}

impl Axis {
    fn new(len: usize, k: usize, s: usize, p: usize) -> Self {
        let (s, p) = (s as isize, p as isize);
        let sigma_min = (-p).div_euclid(s);
        let sigma_max = (k as isize - 1 - p).div_euclid(s);
        Self { len, sigma_min, extra: (sigma_max - sigma_min) as usize }
    }

    /// Phase and shift of tap `t`: `t − p = s·σ + φ`; returns `(φ, σ − σ_min)`.
    fn tap(&self, t: usize, s: usize, p: usize) -> (usize, usize) {
        let v = t as isize - p as isize;
        let (phi, sigma) = (v.rem_euclid(s as isize), v.div_euclid(s as isize));
        (phi as usize, (sigma - self.sigma_min) as usize)
    }

    /// The phase-volume positions `j'` in `0..n` whose input `s·(j' + j0 + σ_min) + φ` lies in
    /// the input, and the input index of the first one.
    fn valid(&self, n: usize, j0: usize, s: usize, phi: usize) -> (Range<usize>, usize) {
        let first = (j0 as isize + self.sigma_min) * s as isize + phi as isize;
        let lo = if first >= 0 { 0 } else { first.unsigned_abs().div_ceil(s) };
        let last = self.len as isize - 1 - first;
        let hi = if last < 0 { 0 } else { (last as usize / s + 1).min(n) };
        let lo = lo.min(hi);
        (lo..hi, (first + (lo * s) as isize).max(0) as usize)
    }
}

/// The phase volumes of one channel for the `od` planes of a block: layout
/// `[φd][φh][φw][jd][jh][jw]` with `jd` counted from the block's first plane.
struct Phases {
    s: usize,
    axes: [Axis; 3],
    /// Lengths of one phase volume: `(planes + extra_d, oh_n + extra_h, ow_n + extra_w)`.
    dims: [usize; 3],
    /// First `od` plane of the block.
    p0: usize,
}

impl Phases {
    fn new(g: &Geometry, planes: &Range<usize>) -> Self {
        let axes = [0, 1, 2].map(|a| Axis::new(g.big[a], g.k, g.stride, g.padding));
        let n = [planes.len(), g.small[1], g.small[2]];
        let dims = [0, 1, 2].map(|a| n[a] + axes[a].extra);
        Self { s: g.stride, axes, dims, p0: planes.start }
    }

    fn volume(&self) -> usize {
        self.dims.iter().product()
    }

    fn len(&self) -> usize {
        self.s.pow(3) * self.volume()
    }

    /// Offset of phase `(φd, φh, φw)`.
    fn phase_offset(&self, phi: [usize; 3]) -> usize {
        ((phi[0] * self.s + phi[1]) * self.s + phi[2]) * self.volume()
    }

    /// Visits every valid phase-volume row: `(phase-volume offset, input offset, run length)`,
    /// where the run takes every `s`-th input value along W.
    fn rows(&self, mut f: impl FnMut(usize, usize, usize)) {
        let (s, [ad, ah, aw], [ld, lh, lw]) = (self.s, self.axes, self.dims);
        for pd in 0..s {
            let (jd, id0) = ad.valid(ld, self.p0, s, pd);
            for ph in 0..s {
                let (jh, ih0) = ah.valid(lh, 0, s, ph);
                for pw in 0..s {
                    let (jw, iw0) = aw.valid(lw, 0, s, pw);
                    if jw.is_empty() {
                        continue;
                    }
                    let base = self.phase_offset([pd, ph, pw]);
                    for (a, d) in jd.clone().enumerate() {
                        let id = id0 + a * s;
                        for (b, hh) in jh.clone().enumerate() {
                            let ih = ih0 + b * s;
                            let off = base + (d * lh + hh) * lw + jw.start;
                            f(off, (id * ah.len + ih) * aw.len + iw0, jw.len());
                        }
                    }
                }
            }
        }
    }

    /// Fills `buf` with the phase volumes of channel `xc` (zero where they leave the input).
    fn build<T: Elem>(&self, xc: &[T], buf: &mut Vec<T>) {
        buf.clear();
        buf.resize(self.len(), T::ZERO);
        let s = self.s;
        self.rows(|off, src, n| {
            let dst = &mut buf[off..off + n];
            if s == 1 {
                dst.copy_from_slice(&xc[src..src + n]);
            } else {
                for (o, &v) in dst.iter_mut().zip(xc[src..].iter().step_by(s)) {
                    *o = v;
                }
            }
        });
    }

    /// Adds the phase volumes in `buf` back into channel `xc` (the adjoint of [`Phases::build`]).
    fn scatter<T: Elem>(&self, buf: &[T], xc: &mut [T]) {
        let s = self.s;
        self.rows(|off, dst, n| {
            let src = &buf[off..off + n];
            if s == 1 {
                for (o, &v) in xc[dst..dst + n].iter_mut().zip(src) {
                    *o += v;
                }
            } else {
                for (o, &v) in xc[dst..].iter_mut().step_by(s).zip(src) {
                    *o += v;
                }
            }
        });
    }

    /// Offset in the phase volumes of the window that col row tap `(kd, kh, kw)` reads: the
    /// run of plane `a` (from the block's first), row `oh` starts at
    /// `offset + (a·lh + oh)·lw`.
    fn window(&self, g: &Geometry, kd: usize, kh: usize, kw: usize) -> usize {
        let (s, p) = (g.stride, g.padding);
        let [(pd, sd), (ph, sh), (pw, sw)] =
            [(0, kd), (1, kh), (2, kw)].map(|(a, t)| self.axes[a].tap(t, s, p));
        self.phase_offset([pd, ph, pw]) + (sd * self.dims[1] + sh) * self.dims[2] + sw
    }
}

/// The taps `(ci, kd, kh, kw)` of a col row.
fn taps(row: usize, k: usize) -> (usize, usize, usize, usize) {
    (row / (k * k * k), (row / (k * k)) % k, (row / k) % k, row % k)
}

/// Runs of `n` values: plane `a` row `b` of a window at `src + (a·lh + b)·lw` in the phase
/// volumes, and at `(a·rows + b)·n` in a col row. `N` is `n` when known at compile time
/// (the common widths), so that each run is a few vector moves instead of a `memcpy` call.
#[derive(Clone, Copy)]
struct Runs {
    planes: usize,
    rows: usize,
    n: usize,
    lh: usize,
    lw: usize,
}

impl Runs {
    #[inline(always)]
    fn each<const N: usize>(&self, mut f: impl FnMut(usize, usize, usize)) {
        let n = if N == 0 { self.n } else { N };
        for a in 0..self.planes {
            for b in 0..self.rows {
                f((a * self.lh + b) * self.lw, (a * self.rows + b) * n, n);
            }
        }
    }

    /// Calls `f(phase offset, col offset, len)` for every run, with `len` a constant for the
    /// common widths.
    fn dispatch(&self, f: impl FnMut(usize, usize, usize)) {
        match self.n {
            4 => self.each::<4>(f),
            8 => self.each::<8>(f),
            16 => self.each::<16>(f),
            32 => self.each::<32>(f),
            _ => self.each::<0>(f),
        }
    }
}

/// The phase volumes and runs of block `b`, and its columns; checks that a buffer of `len`
/// values at row stride `ld` holds the block.
fn setup(g: &Geometry, b: &Block, len: usize, ld: usize) -> (Phases, Runs, usize) {
    let [_, oh_n, ow_n] = g.small;
    let ncols = b.planes.len() * oh_n * ow_n;
    debug_assert!(ld >= ncols && (b.rows.is_empty() || len >= (b.rows.len() - 1) * ld + ncols));
    let ph = Phases::new(g, &b.planes);
    let runs = Runs { planes: b.planes.len(), rows: oh_n, n: ow_n, lh: ph.dims[1], lw: ph.dims[2] };
    (ph, runs, ncols)
}

/// Fills the block `b` of sample `x`'s col matrix into `col`: `rows × planes·plane` values, row
/// `i` at `col[i·ld..]` (`ld ≥ planes·plane`, so that several samples can share one buffer).
/// `scratch` holds the phase volumes of one channel at a time.
pub(crate) fn vol2col_block<T: Elem>(
    x: &[T],
    col: &mut [T],
    ld: usize,
    g: &Geometry,
    b: &Block,
    scratch: &mut Vec<T>,
) {
    let (ph, runs, ncols) = setup(g, b, col.len(), ld);
    let (k, chan) = (g.k, g.big_len());
    let mut built = None;
    for (i, row) in b.rows.clone().enumerate() {
        let (ci, kd, kh, kw) = taps(row, k);
        if built != Some(ci) {
            ph.build(&x[ci * chan..(ci + 1) * chan], scratch);
            built = Some(ci);
        }
        let out = &mut col[i * ld..i * ld + ncols];
        let src = &scratch[ph.window(g, kd, kh, kw)..];
        runs.dispatch(|s, d, n| out[d..d + n].copy_from_slice(&src[s..s + n]));
    }
}

/// The adjoint of [`vol2col_block`]: adds every entry of the block in `col` (row `i` at
/// `col[i·ld..]`) into the voxel of `x` it was read from. `x` is accumulated into, not cleared.
pub(crate) fn col2vol_block<T: Elem>(
    col: &[T],
    ld: usize,
    x: &mut [T],
    g: &Geometry,
    b: &Block,
    scratch: &mut Vec<T>,
) {
    let (ph, runs, ncols) = setup(g, b, col.len(), ld);
    let (k, chan) = (g.k, g.big_len());
    let mut open: Option<usize> = None;
    for (i, row) in b.rows.clone().enumerate() {
        let (ci, kd, kh, kw) = taps(row, k);
        if open != Some(ci) {
            if let Some(prev) = open {
                ph.scatter(scratch, &mut x[prev * chan..(prev + 1) * chan]);
            }
            scratch.clear();
            scratch.resize(ph.len(), T::ZERO);
            open = Some(ci);
        }
        let src = &col[i * ld..i * ld + ncols];
        let dst = &mut scratch[ph.window(g, kd, kh, kw)..];
        runs.dispatch(|s, d, n| {
            for (o, &v) in dst[s..s + n].iter_mut().zip(&src[d..d + n]) {
                *o += v;
            }
        });
    }
    if let Some(prev) = open {
        ph.scatter(scratch, &mut x[prev * chan..(prev + 1) * chan]);
    }
}
