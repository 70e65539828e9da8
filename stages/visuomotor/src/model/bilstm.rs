//! The `bilstm_attention` motor network (`specs/visuomotor.md`): at each step t, a bidirectional
//! layer-normalized LSTM reads the window of the last W inputs `x_{t−W+1} … x_t` (zeros before
//! the sequence starts), attention over the window's steps pools its outputs, and the mixture
//! density head reads the pooled vector.
//!
//! ```text
//! o_k   = →h_k ‖ ←h_k                        (2H), k = 1 … W
//! e_k   = vᵀ tanh(W_a o_k + b_a)
//! α     = softmax_k(e)
//! c_t   = Σ_k α_k o_k  → dropout → MDN head
//! ```
//!
//! Every window is one row of a batch of N·T windows, so the whole sequence is 2·W cell steps.
//! Dropout on c_t uses the stream `("motor/dropout", iteration)` as the stacked network does.

use candle_core::{Result, Tensor, Var, D};
use rand::Rng;
use train::Init;

use super::motor::{MotorConfig, Pass};
use crate::nn::lstm::LstmCell;
use crate::nn::mdn::{raw_width, Mixture};

/// The network's variables.
pub struct BiLstmAttention {
    pub config: MotorConfig,
    pub window: usize,
    pub forward_cell: LstmCell,
    pub backward_cell: LstmCell,
    /// (2H, A), (A), (A): the attention's scoring network, A = H.
    pub w_a: Var,
    pub b_a: Var,
    pub v: Var,
    pub head_w: Var,
    pub head_b: Var,
}

impl BiLstmAttention {
    /// A network over windows of `window` steps, its variables named `motor.bilstm.*`.
    pub fn new(init: &mut Init, config: MotorConfig, window: usize) -> Result<Self> {
        if window == 0 {
            candle_core::bail!("the attention window needs at least one step");
        }
        let (i, h) = (config.input, config.hidden);
        let std = |fan: usize| (fan as f32).sqrt().recip();
        let out = raw_width(config.components, config.joints);
        Ok(Self {
            config,
            window,
            forward_cell: LstmCell::new(init, "motor.bilstm.forward", i, h)?,
            backward_cell: LstmCell::new(init, "motor.bilstm.backward", i, h)?,
            w_a: init.normal("motor.bilstm.attention.weight", &[2 * h, h], 0.0, std(2 * h))?,
            b_a: init.constant("motor.bilstm.attention.bias", &[h], 0.0)?,
            v: init.normal("motor.bilstm.attention.v", &[h, 1], 0.0, std(h))?,
            head_w: init.normal("motor.head.weight", &[2 * h, out], 0.0, std(2 * h))?,
            head_b: init.constant("motor.head.bias", &[out], 0.0)?,
        })
    }

    /// The windows of `inputs` (N, T, I): (N·T, W, I), row (sample, step), zero-padded.
    pub fn windows(&self, inputs: &Tensor) -> Result<Tensor> {
        let (n, t, i) = inputs.dims3()?;
        let w = self.window;
        let pad = Tensor::zeros((n, w - 1, i), inputs.dtype(), inputs.device())?;
        let padded = Tensor::cat(&[&pad, inputs], 1)?; // (N, W − 1 + T, I)
        let rows: Vec<Tensor> = (0..t).map(|s| padded.narrow(1, s, w)).collect::<Result<_>>()?;
        Tensor::stack(&rows, 1)?.reshape((n * t, w, i))
    }

    /// The attention weights over each window, (N·T, W), and the mixture per step.
    pub fn forward_with_attention(&self, inputs: &Tensor, pass: Pass) -> Result<(Tensor, Mixture)> {
        let c = self.config;
        let (n, t, width) = inputs.dims3()?;
        if width != c.input {
            candle_core::bail!("the motor network takes {} values per step, not {width}", c.input);
        }
        let win = self.windows(inputs)?;
        let rows = n * t;
        let step = |k: usize| win.narrow(1, k, 1).and_then(|x| x.squeeze(1));
        let mut fwd = Vec::with_capacity(self.window);
        let mut s = self.forward_cell.zero_state(rows)?;
        for k in 0..self.window {
            s = self.forward_cell.step(&step(k)?, &s)?;
            fwd.push(s.h.clone());
        }
        let mut bwd = vec![None; self.window];
        let mut s = self.backward_cell.zero_state(rows)?;
        for k in (0..self.window).rev() {
            s = self.backward_cell.step(&step(k)?, &s)?;
            bwd[k] = Some(s.h.clone());
        }
        let outs: Vec<Tensor> = fwd
            .iter()
            .zip(bwd)
            .map(|(f, b)| Tensor::cat(&[f, &b.expect("every step visited")], 1))
            .collect::<Result<_>>()?;
        let o = Tensor::stack(&outs, 1)?; // (R, W, 2H)
        let h2 = 2 * c.hidden;
        let hidden = o.reshape((rows * self.window, h2))?.matmul(self.w_a.as_tensor())?;
        let e = hidden.broadcast_add(self.b_a.as_tensor())?.tanh()?.matmul(self.v.as_tensor())?;
        let alpha = candle_nn::ops::softmax(&e.reshape((rows, self.window))?, D::Minus1)?;
        let context = o.broadcast_mul(&alpha.unsqueeze(2)?)?.sum(1)?; // (R, 2H)
        let context = match pass {
            Pass::Train { seed, iteration } if c.dropout > 0.0 => {
                let mut rng = train::rng::stream(seed, "motor/dropout", iteration);
                let keep = 1.0 - c.dropout;
                let mask: Vec<f32> = (0..rows * h2)
                    .map(|_| if rng.random::<f64>() < keep { (1.0 / keep) as f32 } else { 0.0 })
                    .collect();
                let mask = Tensor::from_vec(mask, (rows, h2), inputs.device())?
                    .to_dtype(inputs.dtype())?;
                (context * mask)?
            }
            _ => context,
        };
        let raw =
            context.matmul(self.head_w.as_tensor())?.broadcast_add(self.head_b.as_tensor())?;
        Ok((alpha, Mixture::from_raw(&raw, c.components, c.joints, c.sigma_floor)?))
    }

    pub fn forward(&self, inputs: &Tensor, pass: Pass) -> Result<Mixture> {
        Ok(self.forward_with_attention(inputs, pass)?.1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn config(input: usize) -> MotorConfig {
        MotorConfig {
            input,
            layers: 1,
            hidden: 6,
            components: 2,
            joints: 3,
            dropout: 0.0,
            sigma_floor: 0.01,
        }
    }

    use crate::testing::normal as values;

    #[test]
    fn windows_hold_the_last_steps_with_zeros_before_the_start() {
        let m = BiLstmAttention::new(&mut Init::new(1, &Device::Cpu), config(1), 3).unwrap();
        let x = Tensor::new(&[[[1f32], [2.0], [3.0], [4.0]]], &Device::Cpu).unwrap();
        let w = m.windows(&x).unwrap().squeeze(2).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(w, [[0.0, 0.0, 1.0], [0.0, 1.0, 2.0], [1.0, 2.0, 3.0], [2.0, 3.0, 4.0]]);
    }

    #[test]
    fn attention_weights_are_a_distribution_and_only_the_window_matters() {
        let m = BiLstmAttention::new(&mut Init::new(2, &Device::Cpu), config(4), 3).unwrap();
        let x = values(&[2, 6, 4], 3);
        let (alpha, mix) = m.forward_with_attention(&x, Pass::Eval).unwrap();
        assert_eq!(alpha.dims(), [12, 3]);
        for row in alpha.to_vec2::<f32>().unwrap() {
            assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5 && row.iter().all(|&a| a > 0.0));
        }
        assert_eq!(mix.means.dims(), [12, 2, 3]);
        // Step 5 reads steps 3..=5 only: changing step 1 leaves it, and changes steps 1..=3.
        let mut y = x.to_vec3::<f32>().unwrap();
        y[0][1][2] += 1.0;
        let y = Tensor::new(y, &Device::Cpu).unwrap();
        let a = m.forward(&x, Pass::Eval).unwrap().logits.to_vec2::<f32>().unwrap();
        let b = m.forward(&y, Pass::Eval).unwrap().logits.to_vec2::<f32>().unwrap();
        assert_eq!(a[0], b[0]);
        assert_ne!(a[1], b[1]);
        assert_ne!(a[3], b[3]);
        assert_eq!(a[4..], b[4..]);
    }

    #[test]
    fn gradients_match_finite_differences() {
        let dev = Device::Cpu;
        let m = BiLstmAttention::new(&mut Init::new(4, &dev), config(2), 2).unwrap();
        let f64v = |v: &Var| {
            Var::from_tensor(&v.as_tensor().to_dtype(candle_core::DType::F64).unwrap()).unwrap()
        };
        let cell = |c: &LstmCell| c.to_dtype(candle_core::DType::F64).unwrap();
        let y = values(&[1, 3, 3], 6).to_dtype(candle_core::DType::F64).unwrap();
        let f = |t: &[Tensor]| {
            let m64 = BiLstmAttention {
                config: m.config,
                window: m.window,
                forward_cell: cell(&m.forward_cell),
                backward_cell: cell(&m.backward_cell),
                w_a: Var::from_tensor(&t[1]).unwrap(),
                b_a: f64v(&m.b_a),
                v: f64v(&m.v),
                head_w: f64v(&m.head_w),
                head_b: f64v(&m.head_b),
            };
            m64.forward(&t[0], Pass::Eval).unwrap().nll(&y.reshape((3, 3)).unwrap()).unwrap()
        };
        let x = values(&[1, 3, 2], 5).to_dtype(candle_core::DType::F64).unwrap();
        let w_a = m.w_a.as_tensor().to_dtype(candle_core::DType::F64).unwrap();
        train::gradcheck::check_gradients(&[x, w_a], &f, 12, 1e-6);
    }
}
