//! The motor network's recurrent cell: an LSTM with layer normalization (Ba, Kiros & Hinton,
//! 2016), as `specs/visuomotor.md` asks ("3 stacked LSTMs (hidden 64) with layer norm").
//!
//! One step, for input x (N, I) and state (h, c) (N, H):
//!
//! ```text
//! a      = LN_x(x·W_x) + LN_h(h·W_h) + b          (N, 4H), gates in the order i, f, g, o
//! c'     = σ(a_f) ⊙ c + σ(a_i) ⊙ tanh(a_g)
//! h'     = σ(a_o) ⊙ tanh(LN_c(c'))
//! ```
//!
//! Each LN normalizes over its last axis and has its own gain and bias. The forget gate's bias
//! starts at 1 (so that early training does not forget by default), every other bias at 0; the
//! weights start from N(0, 1/fan_in).

use candle_core::{Result, Tensor, Var, D};
use train::Init;

/// Layer normalization over the last axis with a learned gain and bias.
#[derive(Clone)]
pub struct LayerNorm {
    pub gain: Var,
    pub bias: Var,
    pub eps: f64,
}

impl LayerNorm {
    /// Gain 1 and bias 0 over `dim` features, named `<name>.gain` and `<name>.bias`.
    pub fn new(init: &mut Init, name: &str, dim: usize) -> Result<Self> {
        Ok(Self {
            gain: init.constant(&format!("{name}.gain"), &[dim], 1.0)?,
            bias: init.constant(&format!("{name}.bias"), &[dim], 0.0)?,
            eps: 1e-5,
        })
    }

    /// A copy with its variables in `dtype` (the tests check the layers in f64).
    pub fn to_dtype(&self, dtype: candle_core::DType) -> Result<Self> {
        let v = |x: &Var| Var::from_tensor(&x.as_tensor().to_dtype(dtype)?);
        Ok(Self { gain: v(&self.gain)?, bias: v(&self.bias)?, eps: self.eps })
    }

    /// `(x − mean) / sqrt(var + eps) · gain + bias` over the last axis (biased variance).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let centered = x.broadcast_sub(&x.mean_keepdim(D::Minus1)?)?;
        let var = centered.sqr()?.mean_keepdim(D::Minus1)?;
        let normed = centered.broadcast_div(&(var + self.eps)?.sqrt()?)?;
        normed.broadcast_mul(self.gain.as_tensor())?.broadcast_add(self.bias.as_tensor())
    }
}

/// The state of one LSTM layer: hidden and cell, each (N, H).
#[derive(Clone, Debug)]
pub struct State {
    pub h: Tensor,
    pub c: Tensor,
}

/// One layer-normalized LSTM cell.
#[derive(Clone)]
pub struct LstmCell {
    pub input: usize,
    pub hidden: usize,
    /// (I, 4H)
    pub w_x: Var,
    /// (H, 4H)
    pub w_h: Var,
    /// (4H)
    pub bias: Var,
    pub ln_x: LayerNorm,
    pub ln_h: LayerNorm,
    pub ln_c: LayerNorm,
}

impl LstmCell {
    /// A cell of `input` inputs and `hidden` units, its variables named `<name>.*`.
    pub fn new(init: &mut Init, name: &str, input: usize, hidden: usize) -> Result<Self> {
        let w_x = init.normal(
            &format!("{name}.w_x"),
            &[input, 4 * hidden],
            0.0,
            (input as f32).sqrt().recip(),
        )?;
        let w_h = init.normal(
            &format!("{name}.w_h"),
            &[hidden, 4 * hidden],
            0.0,
            (hidden as f32).sqrt().recip(),
        )?;
        let mut b = vec![0f32; 4 * hidden];
        b[hidden..2 * hidden].fill(1.0);
        let bias =
            init.add(&format!("{name}.bias"), Tensor::from_vec(b, 4 * hidden, init.device)?)?;
        Ok(Self {
            input,
            hidden,
            w_x,
            w_h,
            bias,
            ln_x: LayerNorm::new(init, &format!("{name}.ln_x"), 4 * hidden)?,
            ln_h: LayerNorm::new(init, &format!("{name}.ln_h"), 4 * hidden)?,
            ln_c: LayerNorm::new(init, &format!("{name}.ln_c"), hidden)?,
        })
    }

    /// A copy with its variables in `dtype` (the tests check the cells in f64).
    pub fn to_dtype(&self, dtype: candle_core::DType) -> Result<Self> {
        let v = |x: &Var| Var::from_tensor(&x.as_tensor().to_dtype(dtype)?);
        Ok(Self {
            input: self.input,
            hidden: self.hidden,
            w_x: v(&self.w_x)?,
            w_h: v(&self.w_h)?,
            bias: v(&self.bias)?,
            ln_x: self.ln_x.to_dtype(dtype)?,
            ln_h: self.ln_h.to_dtype(dtype)?,
            ln_c: self.ln_c.to_dtype(dtype)?,
        })
    }

    /// The zero state for a batch of `n`, in the dtype and device of the weights.
    pub fn zero_state(&self, n: usize) -> Result<State> {
        let z = Tensor::zeros((n, self.hidden), self.w_x.dtype(), self.w_x.device())?;
        Ok(State { h: z.clone(), c: z })
    }

    /// One step (see the module docs).
    pub fn step(&self, x: &Tensor, state: &State) -> Result<State> {
        self.step_with(x, state, self.w_x.as_tensor(), self.w_h.as_tensor())
    }

    /// [`Self::step`] with the weight matrices given (the tests differentiate through them).
    fn step_with(&self, x: &Tensor, state: &State, w_x: &Tensor, w_h: &Tensor) -> Result<State> {
        let hx = self.hidden;
        let a = (self.ln_x.forward(&x.matmul(w_x)?)?
            + self.ln_h.forward(&state.h.matmul(w_h)?)?)?
        .broadcast_add(self.bias.as_tensor())?;
        let gate = |k: usize| a.narrow(1, k * hx, hx);
        let (i, f) = (candle_nn::ops::sigmoid(&gate(0)?)?, candle_nn::ops::sigmoid(&gate(1)?)?);
        let (g, o) = (gate(2)?.tanh()?, candle_nn::ops::sigmoid(&gate(3)?)?);
        let c = ((f * &state.c)? + (i * g)?)?;
        let h = (o * self.ln_c.forward(&c)?.tanh()?)?;
        Ok(State { h, c })
    }

    /// The variables of the cell, in creation order.
    pub fn vars(&self) -> Vec<&Var> {
        vec![
            &self.w_x,
            &self.w_h,
            &self.bias,
            &self.ln_x.gain,
            &self.ln_x.bias,
            &self.ln_h.gain,
            &self.ln_h.bias,
            &self.ln_c.gain,
            &self.ln_c.bias,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    use crate::testing::normal_f64 as values;

    fn rows(t: &Tensor) -> Vec<Vec<f64>> {
        t.to_vec2::<f64>().unwrap()
    }

    /// A cell in f64 whose gains and biases are not the trivial 1 and 0.
    fn cell(input: usize, hidden: usize) -> LstmCell {
        let mut k = 100;
        let mut var = |shape: &[usize], shift: f64| {
            k += 1;
            Var::from_tensor(&((values(shape, k) * 0.5).unwrap() + shift).unwrap()).unwrap()
        };
        let mut ln =
            |dim: usize| LayerNorm { gain: var(&[dim], 1.0), bias: var(&[dim], 0.0), eps: 1e-5 };
        let (ln_x, ln_h, ln_c) = (ln(4 * hidden), ln(4 * hidden), ln(hidden));
        LstmCell {
            input,
            hidden,
            w_x: var(&[input, 4 * hidden], 0.0),
            w_h: var(&[hidden, 4 * hidden], 0.0),
            bias: var(&[4 * hidden], 0.0),
            ln_x,
            ln_h,
            ln_c,
        }
    }

    fn sigmoid(x: f64) -> f64 {
        1.0 / (1.0 + (-x).exp())
    }

    fn layer_norm(x: &[f64], gain: &[f64], bias: &[f64]) -> Vec<f64> {
        let n = x.len() as f64;
        let mean = x.iter().sum::<f64>() / n;
        let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        x.iter()
            .zip(gain.iter().zip(bias))
            .map(|(v, (g, b))| (v - mean) / (var + 1e-5).sqrt() * g + b)
            .collect()
    }

    #[test]
    fn a_new_cell_has_the_documented_initial_values() {
        let dev = Device::Cpu;
        let mut init = Init::new(3, &dev);
        let c = LstmCell::new(&mut init, "motor.0", 5, 4).unwrap();
        let bias = c.bias.to_vec1::<f32>().unwrap();
        assert_eq!(bias, [[0f32; 4], [1.0; 4], [0.0; 4], [0.0; 4]].concat());
        let names: Vec<&str> = init.vars.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names.len(), c.vars().len());
        assert_eq!(names[0], "motor.0.w_x");
        let w = c.w_x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let std = (w.iter().map(|v| v * v).sum::<f32>() / w.len() as f32).sqrt();
        assert!((std - 5f32.sqrt().recip()).abs() < 0.15, "{std}");
        let s = c.step(&Tensor::ones((2, 5), DType::F32, &dev).unwrap(), &c.zero_state(2).unwrap());
        assert_eq!(s.unwrap().h.dims(), [2, 4]);
    }

    #[test]
    fn layer_norm_matches_the_formula() {
        let var = |seed| Var::from_tensor(&values(&[5], seed)).unwrap();
        let ln = LayerNorm { gain: var(1), bias: var(2), eps: 1e-5 };
        let x = values(&[3, 5], 3);
        let got = rows(&ln.forward(&x).unwrap());
        let (g, b) = (ln.gain.to_vec1::<f64>().unwrap(), ln.bias.to_vec1::<f64>().unwrap());
        for (row, want) in rows(&x).iter().zip(&got) {
            let direct = layer_norm(row, &g, &b);
            for (a, w) in direct.iter().zip(want) {
                assert!((a - w).abs() < 1e-12, "{a} vs {w}");
            }
        }
    }

    #[test]
    fn a_step_matches_the_equations_computed_directly() {
        let (input, hidden, n) = (4, 3, 2);
        let c = cell(input, hidden);
        let (x, h, cc) = (values(&[n, input], 7), values(&[n, hidden], 8), values(&[n, hidden], 9));
        let next = c.step(&x, &State { h: h.clone(), c: cc.clone() }).unwrap();
        let w_x = rows(c.w_x.as_tensor());
        let w_h = rows(c.w_h.as_tensor());
        let v = |t: &Var| t.to_vec1::<f64>().unwrap();
        let bias = v(&c.bias);
        for r in 0..n {
            let (xr, hr, cr) = (&rows(&x)[r], &rows(&h)[r], &rows(&cc)[r]);
            let mul = |v: &[f64], w: &[Vec<f64>]| -> Vec<f64> {
                (0..4 * hidden).map(|j| v.iter().zip(w).map(|(a, row)| a * row[j]).sum()).collect()
            };
            let ax = layer_norm(&mul(xr, &w_x), &v(&c.ln_x.gain), &v(&c.ln_x.bias));
            let ah = layer_norm(&mul(hr, &w_h), &v(&c.ln_h.gain), &v(&c.ln_h.bias));
            let a: Vec<f64> = (0..4 * hidden).map(|j| ax[j] + ah[j] + bias[j]).collect();
            let c_next: Vec<f64> = (0..hidden)
                .map(|k| sigmoid(a[hidden + k]) * cr[k] + sigmoid(a[k]) * a[2 * hidden + k].tanh())
                .collect();
            let lc = layer_norm(&c_next, &v(&c.ln_c.gain), &v(&c.ln_c.bias));
            let h_next: Vec<f64> =
                (0..hidden).map(|k| sigmoid(a[3 * hidden + k]) * lc[k].tanh()).collect();
            for k in 0..hidden {
                assert!((rows(&next.c)[r][k] - c_next[k]).abs() < 1e-12);
                assert!((rows(&next.h)[r][k] - h_next[k]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn gradients_through_three_steps_match_finite_differences() {
        let (input, hidden, n) = (3, 4, 2);
        let c = cell(input, hidden);
        let probe = values(&[n, hidden], 20);
        // Inputs: the three step inputs, the initial state and both weight matrices.
        let f = |t: &[Tensor]| {
            let mut s = State { h: t[3].clone(), c: t[4].clone() };
            for x in &t[..3] {
                s = c.step_with(x, &s, &t[5], &t[6]).unwrap();
            }
            ((s.h * &probe).unwrap().sum_all().unwrap() + s.c.sqr().unwrap().sum_all().unwrap())
                .unwrap()
        };
        let inputs = [
            values(&[n, input], 11),
            values(&[n, input], 12),
            values(&[n, input], 13),
            values(&[n, hidden], 14),
            values(&[n, hidden], 15),
            c.w_x.as_tensor().clone(),
            c.w_h.as_tensor().clone(),
        ];
        train::gradcheck::check_gradients(&inputs, &f, 9, 1e-6);
    }
}
