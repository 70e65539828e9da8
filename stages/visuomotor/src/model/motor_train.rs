//! Training the motor network: its data (per demonstration, the per-frame inputs
//! `z ‖ task ‖ object ‖ colour` and the next frame's joints), seeded batches of windows, Adam,
//! and checkpoints of format `pipeline-motor/1` (variables, moments, configuration, progress)
//! from which a resumed run ends byte-identical to an uninterrupted one.

use candle_core::{Device, Result, Tensor};
use rand::Rng;
use train::checkpoint::{self, Progress, Tensors};
use train::{Adam, AdamConfig, Init};

use super::motor::{MotorConfig, Pass};
use super::net::{Cell, MotorNet};

pub const FORMAT: &str = "pipeline-motor/1";

/// One demonstration: `inputs[t]` the network's input at frame t and `targets[t]` the joints
/// of frame t + 1 (the targets commanded at t), for t < len − 1; with
/// [`MotorTrainer::proprioception`], the change from frame t's joints to them.
#[derive(Clone, Debug, PartialEq)]
pub struct Sequence {
    pub inputs: Vec<Vec<f32>>,
    pub targets: Vec<[f32; 7]>,
}

/// The motor network with its optimizer, seed and progress.
pub struct MotorTrainer {
    pub motor: MotorNet,
    pub adam: Adam,
    pub seed: u64,
    pub step: u64,
    /// Steps per training window.
    pub window: usize,
    /// Whether the input also holds the arm's joints at the frame (after the latent) and the
    /// network predicts the change to the next frame's joints rather than the joints
    /// themselves (see [`crate::policy::motor_input`]).
    pub proprioception: bool,
}

impl MotorTrainer {
    /// A fresh network of `cell` for `config`, Adam at `lr` (β₁ 0.9, β₂ 0.999), trained on
    /// windows of `window` steps.
    pub fn new(
        config: MotorConfig,
        cell: Cell,
        window: usize,
        lr: f64,
        seed: u64,
        device: &Device,
    ) -> Result<Self> {
        if window == 0 {
            candle_core::bail!("the training window needs at least one step");
        }
        let mut init = Init::new(seed, device);
        let motor = MotorNet::new(&mut init, config, cell)?;
        let adam = Adam::new(init.vars, AdamConfig { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8 })?;
        Ok(Self { motor, adam, seed, step: 0, window, proprioception: false })
    }

    /// The same trainer reading the arm's joints (see [`Self::proprioception`]).
    pub fn with_proprioception(self, proprioception: bool) -> Self {
        Self { proprioception, ..self }
    }

    /// A batch of `batch` windows: sequences drawn from the stream `("motor/batch", step)`, each
    /// window starting at a uniform position (the whole sequence when it is shorter, which
    /// the batch then is as long as).
    fn batch(&self, data: &[Sequence], batch: usize, device: &Device) -> Result<(Tensor, Tensor)> {
        let mut rng = train::rng::stream(self.seed, "motor/batch", self.step);
        let rows = train::rng::batch_indices(&mut rng, data.len(), batch);
        let len = rows.iter().map(|&r| data[r].targets.len()).min().unwrap_or(0).min(self.window);
        if len == 0 {
            candle_core::bail!("a demonstration has fewer than two frames");
        }
        let width = self.motor.config().input;
        let (mut x, mut y) =
            (Vec::with_capacity(batch * len * width), Vec::with_capacity(batch * len * 7));
        for &r in &rows {
            let s = &data[r];
            let start = rng.random_range(0..=s.targets.len() - len);
            for t in start..start + len {
                if s.inputs[t].len() != width {
                    candle_core::bail!(
                        "an input of {} values for a network of {width}",
                        s.inputs[t].len()
                    );
                }
                x.extend_from_slice(&s.inputs[t]);
                y.extend_from_slice(&s.targets[t]);
            }
        }
        Ok((
            Tensor::from_vec(x, (rows.len(), len, width), device)?,
            Tensor::from_vec(y, (rows.len(), len, 7), device)?,
        ))
    }

    /// One step on a batch of `batch` windows; the loss (mean NLL).
    pub fn train_step(&mut self, data: &[Sequence], batch: usize) -> Result<f32> {
        if data.is_empty() {
            candle_core::bail!("no demonstrations to train on");
        }
        let device = self.motor.device();
        let (x, y) = self.batch(data, batch, &device)?;
        let loss =
            self.motor.loss(&x, &y, Pass::Train { seed: self.seed, iteration: self.step })?;
        self.adam.step(&loss.backward()?)?;
        self.step += 1;
        loss.to_scalar::<f32>()
    }

    pub fn to_bytes(&self) -> train::Result<Vec<u8>> {
        let mut tensors = Tensors::new();
        for (name, var) in &self.adam.vars {
            checkpoint::put(&mut tensors, name.clone(), var.as_tensor())?;
        }
        self.adam.save_moments(&mut tensors)?;
        let progress = Progress {
            iteration: self.step,
            seed: self.seed,
            generator_steps: self.adam.step,
            discriminator_steps: 0,
        };
        let extra = [
            ("window", self.window.to_string()),
            ("lr", self.adam.config.lr.to_bits().to_string()),
            ("cell", self.motor.cell().to_text()),
            ("proprioception", self.proprioception.to_string()),
        ];
        checkpoint::write_training(
            &tensors,
            FORMAT,
            config_json(&self.motor.config()),
            &progress,
            &extra,
        )
    }

    pub fn from_bytes(bytes: &[u8], device: &Device) -> train::Result<Self> {
        let (tensors, meta, progress) =
            checkpoint::read_training(bytes, FORMAT, " (not a motor network's checkpoint)")?;
        let config = config_from_json(checkpoint::meta(&meta, "architecture")?)
            .map_err(train::Error::Checkpoint)?;
        let window = checkpoint::meta_u64(&meta, "window")? as usize;
        let lr = f64::from_bits(checkpoint::meta_u64(&meta, "lr")?);
        let text = checkpoint::meta(&meta, "cell")?;
        let cell = Cell::from_text(text)
            .ok_or_else(|| train::Error::Checkpoint(format!("unknown cell `{text}`")))?;
        // Absent in checkpoints from before the option: the latent and command only.
        let proprioception = match meta.get("proprioception").map(String::as_str) {
            None | Some("false") => false,
            Some("true") => true,
            Some(other) => {
                return Err(train::Error::Checkpoint(format!("proprioception `{other}`")));
            }
        };
        let mut t = Self::new(config, cell, window, lr, progress.seed, device)?
            .with_proprioception(proprioception);
        let what = "this configuration";
        for (name, var) in &t.adam.vars {
            var.set(&checkpoint::take(&tensors, name, var.dims(), var.device(), what)?)?;
        }
        t.adam.load_moments(&tensors, what)?;
        t.adam.step = progress.generator_steps;
        t.step = progress.iteration;
        Ok(t)
    }
}

/// The configuration as the checkpoint's `architecture` JSON.
pub fn config_json(c: &MotorConfig) -> String {
    serde_json::json!({
        "input": c.input, "layers": c.layers, "hidden": c.hidden, "components": c.components,
        "joints": c.joints, "dropout": c.dropout, "sigma_floor": c.sigma_floor,
    })
    .to_string()
}

pub fn config_from_json(text: &str) -> std::result::Result<MotorConfig, String> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| e.to_string())?;
    let f = |k: &str| v[k].as_f64().ok_or_else(|| format!("architecture: `{k}` is missing"));
    Ok(MotorConfig {
        input: f("input")? as usize,
        layers: f("layers")? as usize,
        hidden: f("hidden")? as usize,
        components: f("components")? as usize,
        joints: f("joints")? as usize,
        dropout: f("dropout")?,
        sigma_floor: f("sigma_floor")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> MotorConfig {
        MotorConfig {
            input: 3,
            layers: 2,
            hidden: 6,
            components: 2,
            joints: 7,
            dropout: 0.5,
            sigma_floor: 0.01,
        }
    }

    /// Sequences whose next joints are a function of the inputs so far.
    fn data() -> Vec<Sequence> {
        (0..5)
            .map(|k| {
                let len = 12 + k;
                let inputs: Vec<Vec<f32>> = (0..len)
                    .map(|t| vec![(t as f32 * 0.3 + k as f32).sin(), 1.0, k as f32 * 0.1])
                    .collect();
                let targets = (0..len - 1).map(|t| [inputs[t][0] * 0.5; 7]).collect();
                Sequence { inputs: inputs[..len - 1].to_vec(), targets }
            })
            .collect()
    }

    #[test]
    fn resuming_gives_the_bytes_of_an_uninterrupted_run() {
        for cell in [Cell::Lstm, Cell::BiLstmAttention { window: 4 }] {
            resumes(cell);
        }
    }

    fn resumes(cell: Cell) {
        let d = data();
        let mut straight = MotorTrainer::new(config(), cell, 8, 1e-3, 3, &Device::Cpu).unwrap();
        for _ in 0..4 {
            straight.train_step(&d, 3).unwrap();
        }
        let mut first = MotorTrainer::new(config(), cell, 8, 1e-3, 3, &Device::Cpu).unwrap();
        first.train_step(&d, 3).unwrap();
        let saved = first.to_bytes().unwrap();
        let mut resumed = MotorTrainer::from_bytes(&saved, &Device::Cpu).unwrap();
        assert_eq!(resumed.to_bytes().unwrap(), saved);
        for _ in 0..3 {
            resumed.train_step(&d, 3).unwrap();
        }
        assert_eq!(resumed.to_bytes().unwrap(), straight.to_bytes().unwrap());
        assert_eq!(resumed.motor.cell(), cell);
        assert!(MotorTrainer::from_bytes(b"nope", &Device::Cpu).is_err());
    }

    #[test]
    fn training_lowers_the_loss_and_bad_data_is_refused() {
        let d = data();
        let mut t = MotorTrainer::new(
            MotorConfig { dropout: 0.0, ..config() },
            Cell::Lstm,
            10,
            1e-2,
            4,
            &Device::Cpu,
        )
        .unwrap();
        let first = t.train_step(&d, 5).unwrap();
        let mut last = first;
        for _ in 0..80 {
            last = t.train_step(&d, 5).unwrap();
        }
        assert!(last < first - 1.0, "NLL {first} → {last}");
        assert!(t.train_step(&[], 2).is_err());
        let wrong = vec![Sequence { inputs: vec![vec![0.0; 2]; 3], targets: vec![[0.0; 7]; 3] }];
        assert!(t.train_step(&wrong, 1).is_err());
    }
}
