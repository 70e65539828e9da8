//! The three candle custom ops (convolution, its data adjoint, its weight adjoint) whose
//! backward passes are expressed through each other, so that autograd works to any order
//! (candle detaches the gradients of a backward pass unless `CANDLE_GRAD_DO_NOT_DETACH` is set,
//! so a second backward needs that variable).
//!
//! | op             | arguments           | result        | `bwd` of the arguments          |
//! |----------------|---------------------|---------------|---------------------------------|
//! | `ConvFwd`      | big `x`, weight `w` | small `y`     | `BwdData(dy, w)`, `BwdWeight(x, dy)` |
//! | `ConvBwdData`  | small `y`, `w`      | big `x`       | `ConvFwd(dx, w)`, `BwdWeight(dx, y)` |
//! | `ConvBwdWeight`| big `x`, small `y`  | weight `w`    | `BwdData(y, dw)`, `ConvFwd(x, dw)`   |
//!
//! `conv3d` is `ConvFwd`; `conv_transpose3d` is `ConvBwdData` with the geometry turned around.
//! They run on the CPU only: other devices take the tensor-op path of [`crate::gather`].

use crate::geom::Geometry;
use crate::kernel::{self, Elem};
use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};

/// Which of the three maps an op computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Fwd,
    BwdData,
    BwdWeight,
}

/// One of the three maps of a convolution with a fixed geometry.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ConvOp {
    kind: Kind,
    g: Geometry,
}

impl ConvOp {
    pub fn fwd(g: Geometry) -> Self {
        Self { kind: Kind::Fwd, g }
    }
    pub fn bwd_data(g: Geometry) -> Self {
        Self { kind: Kind::BwdData, g }
    }
    pub fn bwd_weight(g: Geometry) -> Self {
        Self { kind: Kind::BwdWeight, g }
    }

    fn big_dims(&self, n: usize) -> Vec<usize> {
        let [d, h, w] = self.g.big;
        vec![n, self.g.cin, d, h, w]
    }
    fn small_dims(&self, n: usize) -> Vec<usize> {
        let [d, h, w] = self.g.small;
        vec![n, self.g.cout, d, h, w]
    }
    fn weight_dims(&self) -> Vec<usize> {
        let [kd, kh, kw] = self.g.k;
        vec![self.g.cout, self.g.cin, kd, kh, kw]
    }

    /// The expected argument dimensions for a batch of `n` and the result's dimensions.
    fn dims(&self, n: usize) -> (Vec<usize>, Vec<usize>, Vec<usize>) {
        match self.kind {
            Kind::Fwd => (self.big_dims(n), self.weight_dims(), self.small_dims(n)),
            Kind::BwdData => (self.small_dims(n), self.weight_dims(), self.big_dims(n)),
            Kind::BwdWeight => (self.big_dims(n), self.small_dims(n), self.weight_dims()),
        }
    }

    fn run<T: Elem>(&self, a: &[T], b: &[T], n: usize) -> Vec<T> {
        match self.kind {
            Kind::Fwd => kernel::conv_fwd(a, b, &self.g, n),
            Kind::BwdData => kernel::conv_bwd_data(a, b, &self.g, n),
            Kind::BwdWeight => kernel::conv_bwd_weight(a, b, &self.g, n),
        }
    }
}

/// The contiguous part of `s` that `l` describes, or an error for strided layouts.
fn contiguous<'a, T>(s: &'a [T], l: &Layout, what: &str) -> Result<&'a [T]> {
    match l.contiguous_offsets() {
        Some((start, end)) => Ok(&s[start..end]),
        None => bail!("conv3d: {what} must be contiguous (this is a bug in conv3d)"),
    }
}

impl CustomOp2 for ConvOp {
    fn name(&self) -> &'static str {
        match self.kind {
            Kind::Fwd => "conv3d",
            Kind::BwdData => "conv3d-bwd-data",
            Kind::BwdWeight => "conv3d-bwd-weight",
        }
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let n = l1.dims().first().copied().unwrap_or(0);
        let (d1, d2, dout) = self.dims(n);
        if l1.dims() != d1.as_slice() || l2.dims() != d2.as_slice() {
            bail!(
                "{}: arguments of shapes {:?} and {:?} do not fit the geometry (expected {:?} and {:?})",
                self.name(),
                l1.dims(),
                l2.dims(),
                d1,
                d2
            );
        }
        let storage = match (s1, s2) {
            (CpuStorage::F32(a), CpuStorage::F32(b)) => {
                let a = contiguous(a, l1, "first argument")?;
                let b = contiguous(b, l2, "second argument")?;
                CpuStorage::F32(self.run(a, b, n))
            }
            (CpuStorage::F64(a), CpuStorage::F64(b)) => {
                let a = contiguous(a, l1, "first argument")?;
                let b = contiguous(b, l2, "second argument")?;
                CpuStorage::F64(self.run(a, b, n))
            }
            _ => bail!(
                "{}: unsupported dtypes {:?} and {:?} (f32 or f64, both the same)",
                self.name(),
                s1.dtype(),
                s2.dtype()
            ),
        };
        Ok((storage, Shape::from(dout)))
    }

    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = self.g;
        let grad = grad.contiguous()?;
        // An argument that takes no gradient (a detached weight in the generator step, the
        // real batch entering the discriminator) gets none: candle would compute it and throw
        // it away, and at the paper's widths that is a twelfth of an iteration's GEMM work.
        let want = |t: &Tensor| t.track_op();
        let ga = if want(a) {
            Some(match self.kind {
                // a = x (big), b = w
                Kind::Fwd => grad.apply_op2(b, ConvOp::bwd_data(g))?,
                // a = y (small), b = w; grad is big-shaped
                Kind::BwdData => grad.apply_op2(b, ConvOp::fwd(g))?,
                // a = x (big), b = y (small); grad is weight-shaped
                Kind::BwdWeight => b.apply_op2(&grad, ConvOp::bwd_data(g))?,
            })
        } else {
            None
        };
        let gb = if want(b) {
            Some(match self.kind {
                Kind::Fwd => a.apply_op2(&grad, ConvOp::bwd_weight(g))?,
                Kind::BwdData => grad.apply_op2(a, ConvOp::bwd_weight(g))?,
                Kind::BwdWeight => a.apply_op2(&grad, ConvOp::fwd(g))?,
            })
        } else {
            None
        };
        Ok((ga, gb))
    }
}
