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

/// `out[n,co,o] = Σ_{ci,t} x[n,ci,o·s−p+t] · w[co,ci,t]`.
pub fn conv3d(x: &Arr, w: &Arr, stride: usize, padding: usize) -> Arr {
    let [n, cin, d, h, wd] = x.dims;
    let [cout, cin2, k, _, _] = w.dims;
    assert_eq!(cin, cin2);
    let out_len = |l: usize| (l + 2 * padding - k) / stride + 1;
    let mut out = Arr::zeros([n, cout, out_len(d), out_len(h), out_len(wd)]);
    let [_, _, od, oh, ow] = out.dims;
    for b in 0..n {
        for co in 0..cout {
            for z in 0..od {
                for y in 0..oh {
                    for xx in 0..ow {
                        let mut acc = 0.0;
                        for ci in 0..cin {
                            for kd in 0..k {
                                for kh in 0..k {
                                    for kw in 0..k {
                                        let iz = (z * stride + kd) as isize - padding as isize;
                                        let iy = (y * stride + kh) as isize - padding as isize;
                                        let ix = (xx * stride + kw) as isize - padding as isize;
                                        if iz < 0 || iy < 0 || ix < 0 {
                                            continue;
                                        }
                                        let (iz, iy, ix) = (iz as usize, iy as usize, ix as usize);
                                        if iz >= d || iy >= h || ix >= wd {
                                            continue;
                                        }
                                        acc += x.data[x.idx([b, ci, iz, iy, ix])]
                                            * w.data[w.idx([co, ci, kd, kh, kw])];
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
    let [n, cin, d, h, wd] = x.dims;
    let [cin2, cout, k, _, _] = w.dims;
    assert_eq!(cin, cin2);
    let out_len = |l: usize| (l - 1) * stride + k + out_pad - 2 * padding;
    let mut out = Arr::zeros([n, cout, out_len(d), out_len(h), out_len(wd)]);
    let [_, _, od, oh, ow] = out.dims;
    for b in 0..n {
        for ci in 0..cin {
            for z in 0..d {
                for y in 0..h {
                    for xx in 0..wd {
                        let v = x.data[x.idx([b, ci, z, y, xx])];
                        for co in 0..cout {
                            for kd in 0..k {
                                for kh in 0..k {
                                    for kw in 0..k {
                                        let oz = (z * stride + kd) as isize - padding as isize;
                                        let oy = (y * stride + kh) as isize - padding as isize;
                                        let ox = (xx * stride + kw) as isize - padding as isize;
                                        if oz < 0 || oy < 0 || ox < 0 {
                                            continue;
                                        }
                                        let (oz, oy, ox) = (oz as usize, oy as usize, ox as usize);
                                        if oz >= od || oy >= oh || ox >= ow {
                                            continue;
                                        }
                                        let i = out.idx([b, co, oz, oy, ox]);
                                        out.data[i] += v * w.data[w.idx([ci, co, kd, kh, kw])];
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
