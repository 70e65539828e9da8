//! Either motor network behind one interface (`train_motor`'s `cell`): the stacked LSTM of
//! [`super::motor`] or the `bilstm_attention` variant of [`super::bilstm`], for training
//! (whole windows) and for the closed loop (a step at a time: the LSTM carries its states, the
//! BiLSTM keeps the last W inputs and reads them again each step).

use std::collections::VecDeque;

use candle_core::{Device, Result, Tensor};
use train::Init;

use super::bilstm::BiLstmAttention;
use super::motor::{Motor, MotorConfig, Pass};
use crate::nn::lstm::State;
use crate::nn::mdn::Mixture;

/// Which cell, with the BiLSTM's attention window.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cell {
    Lstm,
    BiLstmAttention { window: usize },
}

impl Cell {
    /// `lstm` or `bilstm_attention:W` (the checkpoint's text).
    pub fn to_text(self) -> String {
        match self {
            Cell::Lstm => "lstm".into(),
            Cell::BiLstmAttention { window } => format!("bilstm_attention:{window}"),
        }
    }

    pub fn from_text(text: &str) -> Option<Self> {
        match text.split_once(':') {
            None if text == "lstm" => Some(Cell::Lstm),
            Some(("bilstm_attention", w)) => {
                w.parse().ok().map(|window| Cell::BiLstmAttention { window })
            }
            _ => None,
        }
    }
}

/// A motor network of either cell.
pub enum MotorNet {
    Lstm(Motor),
    BiLstmAttention(Box<BiLstmAttention>),
}

/// The closed-loop memory of one run of a batch.
pub enum Rollout {
    Lstm(Vec<State>),
    Window(VecDeque<Tensor>),
}

impl MotorNet {
    pub fn new(init: &mut Init, config: MotorConfig, cell: Cell) -> Result<Self> {
        Ok(match cell {
            Cell::Lstm => MotorNet::Lstm(Motor::new(init, config)?),
            Cell::BiLstmAttention { window } => {
                MotorNet::BiLstmAttention(Box::new(BiLstmAttention::new(init, config, window)?))
            }
        })
    }

    pub fn config(&self) -> MotorConfig {
        match self {
            MotorNet::Lstm(m) => m.config,
            MotorNet::BiLstmAttention(m) => m.config,
        }
    }

    pub fn cell(&self) -> Cell {
        match self {
            MotorNet::Lstm(_) => Cell::Lstm,
            MotorNet::BiLstmAttention(m) => Cell::BiLstmAttention { window: m.window },
        }
    }

    pub fn device(&self) -> Device {
        match self {
            MotorNet::Lstm(m) => m.head_w.device().clone(),
            MotorNet::BiLstmAttention(m) => m.head_w.device().clone(),
        }
    }

    /// The mixture at every step of `inputs` (N, T, I), rows (sample, step).
    pub fn forward(&self, inputs: &Tensor, pass: Pass) -> Result<Mixture> {
        match self {
            MotorNet::Lstm(m) => m.forward(inputs, pass),
            MotorNet::BiLstmAttention(m) => m.forward(inputs, pass),
        }
    }

    /// The mean negative log-likelihood of `targets` (N, T, D).
    pub fn loss(&self, inputs: &Tensor, targets: &Tensor, pass: Pass) -> Result<Tensor> {
        let (n, steps, d) = targets.dims3()?;
        self.forward(inputs, pass)?.nll(&targets.reshape((n * steps, d))?)
    }

    /// The empty closed-loop memory for a batch of `n`.
    pub fn rollout(&self, n: usize) -> Result<Rollout> {
        Ok(match self {
            MotorNet::Lstm(m) => Rollout::Lstm(m.zero_states(n)?),
            MotorNet::BiLstmAttention(_) => Rollout::Window(VecDeque::new()),
        })
    }

    /// One closed-loop step: the mixture for this frame's inputs `x` (N, I), in evaluation; the
    /// numbers [`Self::forward`] gives for the last step of the sequence so far.
    pub fn step(&self, x: &Tensor, memory: &mut Rollout) -> Result<Mixture> {
        match (self, memory) {
            (MotorNet::Lstm(m), Rollout::Lstm(states)) => m.step(x, states),
            (MotorNet::BiLstmAttention(m), Rollout::Window(past)) => {
                past.push_back(x.clone());
                while past.len() > m.window {
                    past.pop_front();
                }
                let seq = Tensor::stack(&past.iter().collect::<Vec<_>>(), 1)?; // (N, len, I)
                let mix = m.forward(&seq, Pass::Eval)?;
                let (n, len) = (x.dim(0)?, past.len());
                // Rows (sample, step): the last step of each sample.
                let last: Vec<u32> = (0..n).map(|s| (s * len + len - 1) as u32).collect();
                let idx = Tensor::new(last, x.device())?;
                let pick = |t: &Tensor| t.contiguous()?.index_select(&idx, 0);
                Ok(Mixture {
                    logits: pick(&mix.logits)?,
                    means: pick(&mix.means)?,
                    sigmas: pick(&mix.sigmas)?,
                })
            }
            _ => candle_core::bail!("a closed-loop memory of the other cell"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::testing::normal as values;

    #[test]
    fn closed_loop_steps_match_the_whole_sequence_for_both_cells() {
        let config = MotorConfig {
            input: 3,
            layers: 2,
            hidden: 5,
            components: 2,
            joints: 7,
            dropout: 0.5,
            sigma_floor: 0.01,
        };
        for cell in [Cell::Lstm, Cell::BiLstmAttention { window: 3 }] {
            assert_eq!(Cell::from_text(&cell.to_text()), Some(cell));
            let net = MotorNet::new(&mut Init::new(2, &Device::Cpu), config, cell).unwrap();
            let x = values(&[2, 6, 3], 1);
            let whole =
                net.forward(&x, Pass::Eval).unwrap().mode().unwrap().to_vec2::<f32>().unwrap();
            let mut memory = net.rollout(2).unwrap();
            for t in 0..6 {
                let xt = x.narrow(1, t, 1).unwrap().squeeze(1).unwrap();
                let mode =
                    net.step(&xt, &mut memory).unwrap().mode().unwrap().to_vec2::<f32>().unwrap();
                for s in 0..2 {
                    let want = &whole[s * 6 + t];
                    let close = mode[s].iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-5);
                    assert!(close, "{cell:?} sample {s} step {t}: {:?} vs {want:?}", mode[s]);
                }
            }
        }
        assert_eq!(Cell::from_text("gru"), None);
    }
}
