//! Tests of the conv3d crate against a naive reference, finite differences and threads.

mod axes;
mod blocks;
mod conv2d;
mod determinism;
mod forward;
mod grad;
mod matmul;
mod naive;
mod tensor_ops;
mod torch_fixture;
mod util;
