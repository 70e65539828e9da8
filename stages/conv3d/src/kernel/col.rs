//! vol2col and col2vol on blocks of the col matrix, through phase volumes.
//!
//! The col matrix of one sample has `cin · kd · kh · kw` rows, ordered `(ci, td, th, tw)` like the
//! weight, and one column per voxel `(od, oh, ow)` of the small side:
//! `col[(ci,td,th,tw), (od,oh,ow)] = x[ci, od·s−p+td·e, oh·s−p+th·e, ow·s−p+tw·e]` with the
//! stride `s`, padding `p` and dilation `e` of each axis (zero in the padding). The kernels never
//! build it whole: a [`Block`] is a range of rows times a slab of whole `od` planes (or a range
//! of `oh` lines of one plane, when a plane alone is too large), small enough to stay in the L2
//! cache next to the GEMM that consumes it.
//!
//! A strided gather with a border test per element is slow, so both maps go through the *phase
//! volumes* of one input channel: along each axis, tap `t` reads input `s·(o + σ) + φ` with
//! `t·e − p = s·σ + φ` and `0 ≤ φ < s`, so the phase volume `P_φ[j] = x[s·j + φ]` (zero outside
//! the input, `j` from `σ_min` to `n − 1 + σ_max`) turns every col row into a shifted window of
//! one phase volume: runs of `ow_n` contiguous values, no tests, no strides. Building the
//! `sd·sh·sw` phase volumes of a channel costs one strided pass over it; every tap then copies
//! contiguous runs. col2vol is the adjoint: it adds runs into zeroed phase volumes and scatters
//! them back.

use super::Elem;
use crate::geom::Geometry;
use std::ops::Range;

/// A block of the col matrix: rows `rows` and the columns of the `oh` lines `lines` of each of
/// the `od` planes `planes` (all lines when the block holds several planes). Its columns are
/// contiguous in the small side: see [`Block::col_start`].
#[derive(Clone, Debug)]
pub(crate) struct Block {
    pub rows: Range<usize>,
    pub planes: Range<usize>,
    pub lines: Range<usize>,
    /// Per row of the block, the offset in the phase volumes of the window it reads
    /// ([`Phases::window`]): the same for every sample, so computed once per block rather than
    /// per row and sample (the 4³ and 2×2 layers have thousands of rows of a few columns).
    windows: Vec<usize>,
}

impl Block {
    pub fn new(
        g: &Geometry,
        rows: Range<usize>,
        planes: Range<usize>,
        lines: Range<usize>,
    ) -> Self {
        let mut b = Self { rows, planes, lines, windows: Vec::new() };
        let ph = Phases::new(g, &b);
        b.windows = b.rows.clone().map(|row| ph.window(g, taps(row, g.k).1)).collect();
        b
    }

    /// Number of columns: small-side voxels of the block.
    pub fn cols(&self, g: &Geometry) -> usize {
        self.planes.len() * self.lines.len() * g.small[2]
    }

    /// The small-side voxel of the block's first column.
    pub fn col_start(&self, g: &Geometry) -> usize {
        (self.planes.start * g.small[1] + self.lines.start) * g.small[2]
    }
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
    fn new(g: &Geometry, axis: usize) -> Self {
        let (s, p) = (g.stride[axis] as isize, g.padding[axis] as isize);
        let reach = ((g.k[axis] - 1) * g.dilation[axis]) as isize;
        let sigma_min = (-p).div_euclid(s);
        let sigma_max = (reach - p).div_euclid(s);
        Self { len: g.big[axis], sigma_min, extra: (sigma_max - sigma_min) as usize }
    }

    /// Phase and shift of tap `t`: `t·e − p = s·σ + φ`; returns `(φ, σ − σ_min)`.
    fn tap(&self, t: usize, s: usize, p: usize, e: usize) -> (usize, usize) {
        let v = (t * e) as isize - p as isize;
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

/// The phase volumes of one channel for the planes and lines of a block: layout
/// `[φd][φh][φw][jd][jh][jw]` with `jd` counted from the block's first plane and `jh` from its
/// first line.
struct Phases {
    /// Strides along D, H, W.
    s: [usize; 3],
    axes: [Axis; 3],
    /// Lengths of one phase volume: `(planes + extra_d, lines + extra_h, ow_n + extra_w)`.
    dims: [usize; 3],
    /// First `od` plane and first `oh` line of the block.
    p0: usize,
    h0: usize,
}

impl Phases {
    fn new(g: &Geometry, b: &Block) -> Self {
        let axes = [0, 1, 2].map(|a| Axis::new(g, a));
        let n = [b.planes.len(), b.lines.len(), g.small[2]];
        let dims = [0, 1, 2].map(|a| n[a] + axes[a].extra);
        Self { s: g.stride, axes, dims, p0: b.planes.start, h0: b.lines.start }
    }

    fn volume(&self) -> usize {
        self.dims.iter().product()
    }

    fn len(&self) -> usize {
        self.s.iter().product::<usize>() * self.volume()
    }

    /// Offset of phase `(φd, φh, φw)`.
    fn phase_offset(&self, phi: [usize; 3]) -> usize {
        ((phi[0] * self.s[1] + phi[1]) * self.s[2] + phi[2]) * self.volume()
    }

    /// Visits every valid phase-volume row: `(phase-volume offset, input offset, run length)`,
    /// where the run takes every `sw`-th input value along W.
    fn rows(&self, mut f: impl FnMut(usize, usize, usize)) {
        let ([sd, sh, sw], [ad, ah, aw], [ld, lh, lw]) = (self.s, self.axes, self.dims);
        for pd in 0..sd {
            let (jd, id0) = ad.valid(ld, self.p0, sd, pd);
            for ph in 0..sh {
                let (jh, ih0) = ah.valid(lh, self.h0, sh, ph);
                for pw in 0..sw {
                    let (jw, iw0) = aw.valid(lw, 0, sw, pw);
                    if jw.is_empty() {
                        continue;
                    }
                    let base = self.phase_offset([pd, ph, pw]);
                    for (a, d) in jd.clone().enumerate() {
                        let id = id0 + a * sd;
                        for (b, hh) in jh.clone().enumerate() {
                            let ih = ih0 + b * sh;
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
        let s = self.s[2];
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
        let s = self.s[2];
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

    /// Offset in the phase volumes of the window that col row tap `(td, th, tw)` reads: the
    /// run of plane `a` (from the block's first), line `b` (from its first) starts at
    /// `offset + (a·lh + b)·lw`.
    fn window(&self, g: &Geometry, t: [usize; 3]) -> usize {
        let [(pd, sd), (ph, sh), (pw, sw)] =
            [0, 1, 2].map(|a| self.axes[a].tap(t[a], g.stride[a], g.padding[a], g.dilation[a]));
        self.phase_offset([pd, ph, pw]) + (sd * self.dims[1] + sh) * self.dims[2] + sw
    }
}

/// The input channel and taps `(td, th, tw)` of a col row.
fn taps(row: usize, k: [usize; 3]) -> (usize, [usize; 3]) {
    let [kd, kh, kw] = k;
    (row / (kd * kh * kw), [(row / (kh * kw)) % kd, (row / kw) % kh, row % kw])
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
            64 => self.each::<64>(f),
            _ => self.each::<0>(f),
        }
    }
}

/// The phase volumes and runs of block `b`, and its columns; checks that a buffer of `len`
/// values at row stride `ld` holds the block.
fn setup(g: &Geometry, b: &Block, len: usize, ld: usize) -> (Phases, Runs, usize) {
    let ncols = b.cols(g);
    debug_assert!(ld >= ncols && (b.rows.is_empty() || len >= (b.rows.len() - 1) * ld + ncols));
    let ph = Phases::new(g, b);
    let (planes, rows, n) = (b.planes.len(), b.lines.len(), g.small[2]);
    let runs = Runs { planes, rows, n, lh: ph.dims[1], lw: ph.dims[2] };
    (ph, runs, ncols)
}

/// Fills the block `b` of sample `x`'s col matrix into `col`: `rows × cols` values, row `i` at
/// `col[i·ld..]` (`ld ≥ cols`, so that several samples can share one buffer).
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
    let (per_channel, chan) = (g.k.iter().product::<usize>(), g.big_len());
    let mut built = None;
    for (i, (row, &window)) in b.rows.clone().zip(&b.windows).enumerate() {
        let ci = row / per_channel;
        if built != Some(ci) {
            ph.build(&x[ci * chan..(ci + 1) * chan], scratch);
            built = Some(ci);
        }
        let out = &mut col[i * ld..i * ld + ncols];
        let src = &scratch[window..];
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
    let (per_channel, chan) = (g.k.iter().product::<usize>(), g.big_len());
    let mut open: Option<usize> = None;
    for (i, (row, &window)) in b.rows.clone().zip(&b.windows).enumerate() {
        let ci = row / per_channel;
        if open != Some(ci) {
            if let Some(prev) = open {
                ph.scatter(scratch, &mut x[prev * chan..(prev + 1) * chan]);
            }
            scratch.clear();
            scratch.resize(ph.len(), T::ZERO);
            open = Some(ci);
        }
        let src = &col[i * ld..i * ld + ncols];
        let dst = &mut scratch[window..];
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
