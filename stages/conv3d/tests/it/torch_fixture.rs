//! Outputs and gradients against numbers produced by PyTorch (`fixtures/gen_torch.py`), which
//! pins the conventions: NCDHW, PyTorch's weight layouts, output sizes and output padding.

use crate::util::rel_err;
use candle_core::{Device, Tensor, Var};
use conv3d::{conv3d, conv_transpose3d, Conv3dParams, ConvTranspose3dParams};
use serde_json::Value;

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

fn dims(v: &Value) -> Vec<usize> {
    v.as_array().expect("array").iter().map(|x| x.as_u64().expect("size") as usize).collect()
}

#[test]
fn matches_pytorch_outputs_and_gradients() {
    let text = include_str!("../../fixtures/torch_conv.json");
    let fixture: Value = serde_json::from_str(text).expect("fixture json");
    let cases = fixture["cases"].as_array().expect("cases");
    assert_eq!(cases.len(), 6);
    for case in cases {
        let t = |key: &str, shape: &str| {
            Tensor::from_vec(numbers(&case[key]), dims(&case[shape]), &Device::Cpu).unwrap()
        };
        let x = Var::from_tensor(&t("x", "x_shape")).unwrap();
        let w = Var::from_tensor(&t("w", "w_shape")).unwrap();
        let r = t("r", "y_shape");
        let u = |key: &str| case[key].as_u64().unwrap() as usize;
        let (stride, padding, output_padding) = (u("stride"), u("padding"), u("output_padding"));
        let y = match case["op"].as_str().unwrap() {
            "conv3d" => conv3d(x.as_tensor(), w.as_tensor(), Conv3dParams { stride, padding }),
            _ => {
                let p = ConvTranspose3dParams { stride, padding, output_padding };
                conv_transpose3d(x.as_tensor(), w.as_tensor(), p)
            }
        }
        .unwrap();
        assert_eq!(y.dims(), dims(&case["y_shape"]).as_slice());
        let grads = y.mul(&r).unwrap().sum_all().unwrap().backward().unwrap();
        let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f64>().unwrap();
        let label = format!("{} {:?}", case["op"], case["x_shape"]);
        assert!(rel_err(&flat(&y), &numbers(&case["y"])) < 1e-12, "{label}: output");
        let gx = flat(grads.get(x.as_tensor()).unwrap());
        assert!(rel_err(&gx, &numbers(&case["grad_x"])) < 1e-12, "{label}: input gradient");
        let gw = flat(grads.get(w.as_tensor()).unwrap());
        assert!(rel_err(&gw, &numbers(&case["grad_w"])) < 1e-12, "{label}: weight gradient");
    }
}
