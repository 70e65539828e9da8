//! Outputs and gradients are bit-identical whatever the number of rayon threads.

use crate::util::{random, tensor};
use candle_core::{DType, Tensor, Var};
use conv3d::{conv3d, conv_transpose3d, Conv3dParams, ConvTranspose3dParams};

/// Output, input gradient and weight gradient of both ops, as raw f32 bits.
fn run_all() -> Vec<Vec<u32>> {
    let x = Var::from_tensor(&tensor(&random([11, 5, 9, 8, 7], 1), DType::F32)).unwrap();
    let w = Var::from_tensor(&tensor(&random([6, 5, 4, 4, 4], 2), DType::F32)).unwrap();
    let wt = Var::from_tensor(&tensor(&random([5, 6, 4, 4, 4], 3), DType::F32)).unwrap();
    let y = conv3d(x.as_tensor(), w.as_tensor(), Conv3dParams { stride: 2, padding: 1 }).unwrap();
    let p = ConvTranspose3dParams { stride: 2, padding: 1, output_padding: 1 };
    let z = conv_transpose3d(x.as_tensor(), wt.as_tensor(), p).unwrap();
    let loss =
        y.sqr().unwrap().sum_all().unwrap().add(&z.sqr().unwrap().sum_all().unwrap()).unwrap();
    let grads = loss.backward().unwrap();
    let bits = |t: &Tensor| -> Vec<u32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
    };
    vec![
        bits(&y),
        bits(&z),
        bits(grads.get(x.as_tensor()).unwrap()),
        bits(grads.get(w.as_tensor()).unwrap()),
        bits(grads.get(wt.as_tensor()).unwrap()),
    ]
}

#[test]
fn one_and_two_and_five_threads_agree_bit_for_bit() {
    let with = |threads| {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(run_all)
    };
    let one = with(1);
    assert_eq!(one, with(2));
    assert_eq!(one, with(5));
}
