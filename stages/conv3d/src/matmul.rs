//! A 2-D matrix product on candle tensors through the same GEMM as the convolutions (OpenBLAS
//! with the `openblas` feature), parallel over fixed chunks of the output, whose backward
//! computes only the gradients that are needed.
//!
//! candle's own `matmul` goes through the `gemm` crate and always computes both gradients; the
//! GAN's minibatch discrimination (`(N, 16384) · (16384, 500)` at the paper's widths) and its
//! linear layers use this one instead. Operands may be transposed views: row- or column-major
//! layouts are passed to the GEMM as strides, anything else is made contiguous first. Other
//! devices fall back to candle's `matmul`.

use crate::kernel::{self, Elem, Mat};
use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};

/// `a (m×k) · b (k×n)`.
pub fn matmul(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let (_, k) = a.dims2()?;
    let (k2, _) = b.dims2()?;
    if k != k2 {
        bail!("matmul: shapes {:?} and {:?} do not chain", a.dims(), b.dims());
    }
    if !a.device().is_cpu() {
        return a.matmul(b);
    }
    let a = strided_2d(a)?;
    let b = strided_2d(b)?;
    a.apply_op2(&b, MatmulOp)
}

/// `t` itself when its layout is row- or column-major (a transposed view), else a contiguous copy.
fn strided_2d(t: &Tensor) -> Result<Tensor> {
    let s = t.stride();
    let (r, c) = t.dims2()?;
    if (s[1] == 1 && s[0] >= c) || (s[0] == 1 && s[1] >= r) || r <= 1 || c <= 1 {
        Ok(t.clone())
    } else {
        t.contiguous()
    }
}

struct MatmulOp;

/// The operand of `l` as a GEMM matrix over `data`.
fn operand<T>(data: &[T], l: &Layout) -> Mat<T> {
    let s = l.stride();
    Mat { ptr: data[l.start_offset()..].as_ptr(), rs: s[0] as isize, cs: s[1] as isize }
}

fn run<T: Elem>(a: &[T], la: &Layout, b: &[T], lb: &Layout) -> Vec<T> {
    let (m, k) = (la.dims()[0], la.dims()[1]);
    let n = lb.dims()[1];
    kernel::matmul(m, n, k, operand(a, la), operand(b, lb))
}

impl CustomOp2 for MatmulOp {
    fn name(&self) -> &'static str {
        "blas-matmul"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (m, n) = (l1.dims()[0], l2.dims()[1]);
        // The strides must stay inside the storage: a layout's last element is in bounds.
        let check = |len: usize, l: &Layout| -> Result<()> {
            let d = l.dims();
            let s = l.stride();
            let last =
                l.start_offset() + d[0].saturating_sub(1) * s[0] + d[1].saturating_sub(1) * s[1];
            if d[0] > 0 && d[1] > 0 && last >= len {
                bail!("matmul: layout {l:?} overruns its storage of {len}");
            }
            Ok(())
        };
        let out = match (s1, s2) {
            (CpuStorage::F32(a), CpuStorage::F32(b)) => {
                check(a.len(), l1)?;
                check(b.len(), l2)?;
                CpuStorage::F32(run(a, l1, b, l2))
            }
            (CpuStorage::F64(a), CpuStorage::F64(b)) => {
                check(a.len(), l1)?;
                check(b.len(), l2)?;
                CpuStorage::F64(run(a, l1, b, l2))
            }
            _ => bail!(
                "matmul: unsupported dtypes {:?} and {:?} (f32 or f64, both the same)",
                s1.dtype(),
                s2.dtype()
            ),
        };
        Ok((out, Shape::from((m, n))))
    }

    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let ga = if a.track_op() { Some(matmul(grad, &b.t()?)?) } else { None };
        let gb = if b.track_op() { Some(matmul(&a.t()?, grad)?) } else { None };
        Ok((ga, gb))
    }
}
