//! Naive direct implementations in plain loops (f64), the oracle for the kernels.

/// A dense NCDHW (or weight) array with its dimensions.
#[derive(Clone, Debug)]
pub struct Arr {
    pub dims: [usize; 5],
    pub data: Vec<f64>,
}

impl Arr {
    pub fn zeros(dims: [usize; 5]) -> Self {
        Self { dims, data: vec![0.0; dims.iter().product()] }
    }
    pub fn idx(&self, i: [usize; 5]) -> usize {
        let d = self.dims;
        (((i[0] * d[1] + i[1]) * d[2] + i[2]) * d[3] + i[3]) * d[4] + i[4]
    }
}

/// Per-axis stride, padding and dilation (D, H, W).
#[derive(Clone, Copy, Debug)]
pub struct Axes {
    pub stride: [usize; 3],
    pub padding: [usize; 3],
    pub dilation: [usize; 3],
}

impl Axes {
    pub fn cubic(stride: usize, padding: usize) -> Self {
        Self { stride: [stride; 3], padding: [padding; 3], dilation: [1; 3] }
    }

    /// The big-side position that small-side position `o` and tap `t` meet along axis `a`, if
    /// it lies inside `0..len`.
    fn reach(&self, a: usize, o: usize, t: usize, len: usize) -> Option<usize> {
        let i = (o * self.stride[a] + t * self.dilation[a]) as isize - self.padding[a] as isize;
        (i >= 0 && (i as usize) < len).then_some(i as usize)
    }
}

/// `out[n,co,o] = Σ_{ci,t} x[n,ci,o·s−p+t·e] · w[co,ci,t]`.
pub fn conv3d(x: &Arr, w: &Arr, stride: usize, padding: usize) -> Arr {
    conv3d_axes(x, w, Axes::cubic(stride, padding))
}

/// The convolution with per-axis stride, padding and dilation (PyTorch's output sizes).
pub fn conv3d_axes(x: &Arr, w: &Arr, ax: Axes) -> Arr {
    let [n, cin, d, h, wd] = x.dims;
    let [cout, cin2, kd, kh, kw] = w.dims;
    assert_eq!(cin, cin2);
    let k = [kd, kh, kw];
    let out_len = |a: usize, l: usize| {
        (l + 2 * ax.padding[a] - ax.dilation[a] * (k[a] - 1) - 1) / ax.stride[a] + 1
    };
    let mut out = Arr::zeros([n, cout, out_len(0, d), out_len(1, h), out_len(2, wd)]);
    let [_, _, od, oh, ow] = out.dims;
    for b in 0..n {
        for co in 0..cout {
            for z in 0..od {
                for y in 0..oh {
                    for xx in 0..ow {
                        let mut acc = 0.0;
                        for ci in 0..cin {
                            for td in 0..kd {
                                let Some(iz) = ax.reach(0, z, td, d) else { continue };
                                for th in 0..kh {
                                    let Some(iy) = ax.reach(1, y, th, h) else { continue };
                                    for tw in 0..kw {
                                        let Some(ix) = ax.reach(2, xx, tw, wd) else { continue };
                                        acc += x.data[x.idx([b, ci, iz, iy, ix])]
                                            * w.data[w.idx([co, ci, td, th, tw])];
                                    }
                                }
                            }
                        }
                        let i = out.idx([b, co, z, y, xx]);
                        out.data[i] = acc;
                    }
                }
            }
        }
    }
    out
}

/// PyTorch's transposed convolution with weight `(cin, cout, k, k, k)`: every input voxel
/// scatters `x[n,ci,i] · w[ci,co,t]` to output voxel `i·s − p + t`.
pub fn conv_transpose3d(x: &Arr, w: &Arr, stride: usize, padding: usize, out_pad: usize) -> Arr {
    conv_transpose3d_axes(x, w, Axes::cubic(stride, padding), [out_pad; 3])
}

/// The transposed convolution with per-axis stride, padding, dilation and output padding:
/// every input voxel scatters `x[n,ci,i] · w[ci,co,t]` to output voxel `i·s − p + t·e`.
pub fn conv_transpose3d_axes(x: &Arr, w: &Arr, ax: Axes, out_pad: [usize; 3]) -> Arr {
    let [n, cin, d, h, wd] = x.dims;
    let [cin2, cout, kd, kh, kw] = w.dims;
    assert_eq!(cin, cin2);
    let k = [kd, kh, kw];
    let out_len = |a: usize, l: usize| {
        (l - 1) * ax.stride[a] + ax.dilation[a] * (k[a] - 1) + 1 + out_pad[a] - 2 * ax.padding[a]
    };
    let mut out = Arr::zeros([n, cout, out_len(0, d), out_len(1, h), out_len(2, wd)]);
    let [_, _, od, oh, ow] = out.dims;
    for b in 0..n {
        for ci in 0..cin {
            for z in 0..d {
                for y in 0..h {
                    for xx in 0..wd {
                        let v = x.data[x.idx([b, ci, z, y, xx])];
                        for co in 0..cout {
                            for td in 0..kd {
                                let Some(oz) = ax.reach(0, z, td, od) else { continue };
                                for th in 0..kh {
                                    let Some(oy) = ax.reach(1, y, th, oh) else { continue };
                                    for tw in 0..kw {
                                        let Some(ox) = ax.reach(2, xx, tw, ow) else { continue };
                                        let i = out.idx([b, co, oz, oy, ox]);
                                        out.data[i] += v * w.data[w.idx([ci, co, td, th, tw])];
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    out
}
