//! The motor network (`specs/visuomotor.md`, "Models"): stacked layer-normalized LSTMs over the
//! sequence of per-frame inputs (the latent z with the task, object and colour one-hots), the
//! input also entering every layer above the first, dropout between layers, and a mixture
//! density head over the next joint vector fed by every layer's hidden state.
//!
//! Step t of layer l reads `x_t` (l = 0) or `x_t ‖ drop(h_t^{l−1})` (l > 0); the head reads
//! `drop(h_t^0 ‖ … ‖ h_t^{L−1})`. Dropout (inverted: kept units scaled by 1/(1−p)) draws its
//! masks from the stream `("motor/dropout", iteration)`, one mask per sequence and unit held over
//! the time steps (variational dropout), so a training step is a function of the seed and the
//! iteration; evaluation uses no dropout.

use candle_core::{DType, Device, Result, Tensor, Var};
use rand::Rng;
use train::Init;

use crate::nn::lstm::{LstmCell, State};
use crate::nn::mdn::{raw_width, Mixture};

/// The sizes of a motor network.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotorConfig {
    /// Values per time step of the input (z ‖ task ‖ object ‖ colour).
    pub input: usize,
    pub layers: usize,
    pub hidden: usize,
    pub components: usize,
    /// The joint vector's length (7).
    pub joints: usize,
    pub dropout: f64,
    /// The smallest σ of a mixture component.
    pub sigma_floor: f64,
}

impl MotorConfig {
    /// The spec's network for `input` values per step: 3 layers of 64, 32 components over 7
    /// joints, dropout 0.5, σ ≥ 0.01 (joint values are radians and unit strokes).
    pub fn spec(input: usize) -> Self {
        Self {
            input,
            layers: 3,
            hidden: 64,
            components: 32,
            joints: 7,
            dropout: 0.5,
            sigma_floor: 0.01,
        }
    }
}

/// Whether a forward pass trains (with dropout masks for `iteration`) or evaluates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pass {
    Train { seed: u64, iteration: u64 },
    Eval,
}

/// The motor network's variables.
pub struct Motor {
    pub config: MotorConfig,
    pub cells: Vec<LstmCell>,
    /// (L·H, K·(D + 2)) and (K·(D + 2)).
    pub head_w: Var,
    pub head_b: Var,
}

impl Motor {
    /// A network with its variables created in `init` as `motor.lstm<l>.*` and `motor.head.*`.
    pub fn new(init: &mut Init, config: MotorConfig) -> Result<Self> {
        let mut cells = Vec::with_capacity(config.layers);
        for l in 0..config.layers {
            let input = if l == 0 { config.input } else { config.input + config.hidden };
            cells.push(LstmCell::new(init, &format!("motor.lstm{l}"), input, config.hidden)?);
        }
        let fan_in = config.layers * config.hidden;
        let out = raw_width(config.components, config.joints);
        let head_w =
            init.normal("motor.head.weight", &[fan_in, out], 0.0, (fan_in as f32).sqrt().recip())?;
        let head_b = init.constant("motor.head.bias", &[out], 0.0)?;
        Ok(Self { config, cells, head_w, head_b })
    }

    /// The mixture at every step of `inputs` (N, T, I), as one (N·T)-row mixture in row order
    /// (sample, step).
    pub fn forward(&self, inputs: &Tensor, pass: Pass) -> Result<Mixture> {
        let (n, steps, width) = inputs.dims3()?;
        let c = self.config;
        if width != c.input {
            candle_core::bail!("the motor network takes {} values per step, not {width}", c.input);
        }
        let masks = self.masks(n, inputs.dtype(), inputs.device(), pass)?;
        let mut states = self.zero_states(n)?;
        let mut features = Vec::with_capacity(steps);
        for t in 0..steps {
            let x = inputs.narrow(1, t, 1)?.squeeze(1)?;
            features.push(self.layers_step(&x, &mut states, masks.as_deref())?);
        }
        // (N, T, L·H) → (N·T, L·H), rows in (sample, step) order.
        let features = Tensor::stack(&features, 1)?.reshape((n * steps, c.layers * c.hidden))?;
        let raw =
            features.matmul(self.head_w.as_tensor())?.broadcast_add(self.head_b.as_tensor())?;
        Mixture::from_raw(&raw, c.components, c.joints, c.sigma_floor)
    }

    /// One step of every layer for the inputs `x` (N, I), updating `states`: the head's input
    /// (N, L·H), dropped out by `masks` when given.
    fn layers_step(
        &self,
        x: &Tensor,
        states: &mut [State],
        masks: Option<&[Tensor]>,
    ) -> Result<Tensor> {
        let layers = self.config.layers;
        let mut below: Option<Tensor> = None;
        let mut hidden = Vec::with_capacity(layers);
        for (l, cell) in self.cells.iter().enumerate() {
            let input = match &below {
                None => x.clone(),
                Some(h) => Tensor::cat(&[x, &drop(h, masks.map(|m| &m[l - 1]))?], 1)?,
            };
            states[l] = cell.step(&input, &states[l])?;
            below = Some(states[l].h.clone());
            hidden.push(states[l].h.clone());
        }
        drop(&Tensor::cat(&hidden, 1)?, masks.map(|m| &m[layers - 1]))
    }

    /// The zero states of a batch of `n` closed-loop runs.
    pub fn zero_states(&self, n: usize) -> Result<Vec<State>> {
        self.cells.iter().map(|cell| cell.zero_state(n)).collect()
    }

    /// One evaluation step in closed loop: the mixture for the inputs `x` (N, I) of this frame,
    /// `states` carried from the previous frame (start from [`Self::zero_states`]). The same
    /// numbers as [`Self::forward`] on the whole sequence in evaluation.
    pub fn step(&self, x: &Tensor, states: &mut [State]) -> Result<Mixture> {
        let c = self.config;
        let features = self.layers_step(x, states, None)?;
        let raw =
            features.matmul(self.head_w.as_tensor())?.broadcast_add(self.head_b.as_tensor())?;
        Mixture::from_raw(&raw, c.components, c.joints, c.sigma_floor)
    }

    /// The training loss: the mean negative log-likelihood of `targets` (N, T, D), the joint
    /// vector that follows each step.
    pub fn loss(&self, inputs: &Tensor, targets: &Tensor, pass: Pass) -> Result<Tensor> {
        let (n, steps, d) = targets.dims3()?;
        self.forward(inputs, pass)?.nll(&targets.reshape((n * steps, d))?)
    }

    /// The variables in creation order.
    pub fn vars(&self) -> Vec<&Var> {
        let mut vars: Vec<&Var> = self.cells.iter().flat_map(|c| c.vars()).collect();
        vars.extend([&self.head_w, &self.head_b]);
        vars
    }

    /// One mask per layer output between layers and one for the head's input, (N, H) and
    /// (N, L·H), each unit kept with probability 1 − p and scaled by 1/(1 − p); `None` when
    /// evaluating or without dropout.
    fn masks(
        &self,
        n: usize,
        dtype: DType,
        device: &Device,
        pass: Pass,
    ) -> Result<Option<Vec<Tensor>>> {
        let c = self.config;
        let Pass::Train { seed, iteration } = pass else { return Ok(None) };
        if c.dropout <= 0.0 {
            return Ok(None);
        }
        let mut rng = train::rng::stream(seed, "motor/dropout", iteration);
        let keep = 1.0 - c.dropout;
        let mut mask = |width: usize| -> Result<Tensor> {
            let v: Vec<f32> = (0..n * width)
                .map(|_| if rng.random::<f64>() < keep { (1.0 / keep) as f32 } else { 0.0 })
                .collect();
            Tensor::from_vec(v, (n, width), device)?.to_dtype(dtype)
        };
        let mut masks = Vec::with_capacity(c.layers);
        for _ in 1..c.layers {
            masks.push(mask(c.hidden)?);
        }
        masks.push(mask(c.layers * c.hidden)?);
        Ok(Some(masks))
    }
}

fn drop(x: &Tensor, mask: Option<&Tensor>) -> Result<Tensor> {
    match mask {
        Some(m) => x * m,
        None => Ok(x.clone()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use train::{Adam, AdamConfig};

    fn small(input: usize, dropout: f64) -> MotorConfig {
        MotorConfig {
            input,
            layers: 2,
            hidden: 8,
            components: 3,
            joints: 2,
            dropout,
            sigma_floor: 0.01,
        }
    }

    use crate::testing::normal as values;

    #[test]
    fn the_spec_network_has_the_documented_shapes() {
        let dev = Device::Cpu;
        let mut init = Init::new(1, &dev);
        let m = Motor::new(&mut init, MotorConfig::spec(64 + 2 + 6 + 5)).unwrap();
        assert_eq!(m.cells.len(), 3);
        assert_eq!(m.cells[0].input, 77);
        assert_eq!(m.cells[1].input, 77 + 64);
        assert_eq!(m.head_w.dims(), [192, 32 * 9]);
        assert_eq!(init.vars.len(), m.vars().len());
        let mix = m.forward(&values(&[2, 4, 77], 1), Pass::Eval).unwrap();
        assert_eq!(mix.means.dims(), [8, 32, 7]);
        assert_eq!(mix.mode().unwrap().dims(), [8, 7]);
        assert!(m.forward(&values(&[2, 4, 76], 1), Pass::Eval).is_err());
    }

    #[test]
    fn stepping_in_closed_loop_gives_the_numbers_of_the_whole_sequence() {
        let dev = Device::Cpu;
        let m = Motor::new(&mut Init::new(8, &dev), small(4, 0.5)).unwrap();
        let x = values(&[2, 5, 4], 8);
        let whole = m.forward(&x, Pass::Eval).unwrap().mode().unwrap().to_vec2::<f32>().unwrap();
        let mut states = m.zero_states(2).unwrap();
        for t in 0..5 {
            let xt = x.narrow(1, t, 1).unwrap().squeeze(1).unwrap();
            let mode = m.step(&xt, &mut states).unwrap().mode().unwrap().to_vec2::<f32>().unwrap();
            for s in 0..2 {
                assert_eq!(mode[s], whole[s * 5 + t], "sample {s} step {t}");
            }
        }
    }

    #[test]
    fn a_step_depends_on_the_past_only() {
        // Changing step 3's input leaves the mixtures of steps 0..3 unchanged.
        let dev = Device::Cpu;
        let m = Motor::new(&mut Init::new(2, &dev), small(4, 0.0)).unwrap();
        let x = values(&[1, 5, 4], 2);
        let mut y = x.to_vec3::<f32>().unwrap();
        y[0][3][1] += 1.0;
        let y = Tensor::new(y, &dev).unwrap();
        let a = m.forward(&x, Pass::Eval).unwrap().logits.to_vec2::<f32>().unwrap();
        let b = m.forward(&y, Pass::Eval).unwrap().logits.to_vec2::<f32>().unwrap();
        assert_eq!(a[..3], b[..3]);
        assert_ne!(a[3], b[3]);
    }

    #[test]
    fn dropout_is_seeded_by_iteration_and_absent_in_evaluation() {
        let dev = Device::Cpu;
        let m = Motor::new(&mut Init::new(3, &dev), small(4, 0.5)).unwrap();
        let x = values(&[3, 4, 4], 3);
        let y = values(&[3, 4, 2], 4);
        let loss = |pass| m.loss(&x, &y, pass).unwrap().to_scalar::<f32>().unwrap();
        let t = |iteration| Pass::Train { seed: 9, iteration };
        assert_eq!(loss(t(5)), loss(t(5)));
        assert_ne!(loss(t(5)), loss(t(6)));
        assert_ne!(loss(t(5)), loss(Pass::Eval));
        assert_eq!(loss(Pass::Eval), loss(Pass::Eval));
        let m0 = Motor::new(&mut Init::new(3, &dev), small(4, 0.0)).unwrap();
        assert_eq!(m0.loss(&x, &y, t(5)).unwrap().to_scalar::<f32>().unwrap(), loss(Pass::Eval));
    }

    #[test]
    fn training_fits_a_sequence_that_needs_memory() {
        // The target at step t is the input's first value at step t − 2: only a recurrent
        // network can fit it. Adam at 1e-2 for 300 steps must bring the NLL far below its start.
        // One component, so that the mode is the fitted mean (with several, the heaviest
        // component need not be the one that fits a given step best).
        let dev = Device::Cpu;
        let mut init = Init::new(4, &dev);
        let m = Motor::new(&mut init, MotorConfig { components: 1, ..small(2, 0.0) }).unwrap();
        let mut adam = Adam::new(
            init.vars.clone(),
            AdamConfig { lr: 1e-2, beta1: 0.9, beta2: 0.999, eps: 1e-8 },
        )
        .unwrap();
        let (n, steps) = (16, 8);
        let x = values(&[n, steps, 2], 5);
        let xv = x.to_vec3::<f32>().unwrap();
        let target: Vec<f32> = (0..n)
            .flat_map(|s| {
                let xv = &xv;
                (0..steps).flat_map(move |t| {
                    let v = if t >= 2 { xv[s][t - 2][0] } else { 0.0 };
                    [v, -v]
                })
            })
            .collect();
        let y = Tensor::from_vec(target, (n, steps, 2), &dev).unwrap();
        let first = m.loss(&x, &y, Pass::Eval).unwrap().to_scalar::<f32>().unwrap();
        for i in 0..300 {
            let loss = m.loss(&x, &y, Pass::Train { seed: 1, iteration: i }).unwrap();
            adam.step(&loss.backward().unwrap()).unwrap();
        }
        let last = m.loss(&x, &y, Pass::Eval).unwrap().to_scalar::<f32>().unwrap();
        assert!(last < first - 2.0, "NLL {first} → {last}");
        // The mode predicts the delayed value: no memoryless predictor beats predicting 0 (the
        // target is independent of the step's own input), and this one is well below it.
        let mode = m.forward(&x, Pass::Eval).unwrap().mode().unwrap().to_vec2::<f32>().unwrap();
        let yv = y.reshape((n * steps, 2)).unwrap().to_vec2::<f32>().unwrap();
        let err: f32 =
            mode.iter().zip(&yv).map(|(a, b)| (a[0] - b[0]).abs()).sum::<f32>() / yv.len() as f32;
        let zero: f32 = yv.iter().map(|b| b[0].abs()).sum::<f32>() / yv.len() as f32;
        assert!(err < 0.4 * zero, "mean error {err}, predicting 0: {zero}");
    }

    #[test]
    fn gradients_of_the_loss_match_finite_differences() {
        // In f64, in evaluation (no dropout): the inputs and the head's weight.
        let dev = Device::Cpu;
        let m = Motor::new(&mut Init::new(5, &dev), small(3, 0.0)).unwrap();
        let f64v =
            |v: &Var| Var::from_tensor(&v.as_tensor().to_dtype(DType::F64).unwrap()).unwrap();
        let cells = m.cells.iter().map(|c| c.to_dtype(DType::F64).unwrap()).collect();
        let m64 =
            Motor { config: m.config, cells, head_w: f64v(&m.head_w), head_b: f64v(&m.head_b) };
        let y = values(&[2, 3, 2], 7).to_dtype(DType::F64).unwrap();
        let f = |t: &[Tensor]| {
            let with_head = Motor {
                config: m64.config,
                cells: m64.cells.clone(),
                head_w: Var::from_tensor(&t[1]).unwrap(),
                head_b: m64.head_b.clone(),
            };
            with_head.loss(&t[0], &y, Pass::Eval).unwrap()
        };
        let x = values(&[2, 3, 3], 6).to_dtype(DType::F64).unwrap();
        let head = m64.head_w.as_tensor().clone();
        train::gradcheck::check_gradients(&[x, head], &f, 18, 1e-6);
    }
}
