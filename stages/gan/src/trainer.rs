//! Training (`train_gan`), the policy-gradient finetune (`pg_finetune`, the paper's
//! Algorithm 1) and sampling, on a [`Trainer`] that holds both networks and their optimizers.
//!
//! Iteration k (counted from the start of training, so a resumed run continues the streams)
//! draws its noise from the stream `("noise", k)` and its real batch from `("batch", k)` of the
//! stage seed; nothing else is random, so N iterations, a checkpoint, and N more equal 2N
//! straight.

use std::collections::BTreeMap;
use std::time::Instant;

use candle_core::{Device, Tensor, Var};
use rayon::prelude::*;

use train::checkpoint::{put, take};
use train::loss::{bce_with_logits, weighted_neg_log_sigmoid};
use train::{rng, Adam, AdamConfig};

use crate::arch::Architecture;
use crate::checkpoint::Checkpoint;
use crate::data::Dataset;
use crate::model::{Discriminator, Generator, Mode};
use crate::{GanError, Result};

/// The optimizer settings of a run (the spec's defaults in [`Default`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrainConfig {
    pub batch_size: usize,
    pub lr_g: f64,
    pub lr_d: f64,
    /// The discriminator is updated only while its accuracy on the current batch is below this.
    pub d_accuracy_gate: f64,
    /// Label of real objects in the discriminator loss (smoothed).
    pub real_label: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self { batch_size: 64, lr_g: 0.0025, lr_d: 1e-5, d_accuracy_gate: 0.8, real_label: 0.8 }
    }
}

/// Which way the policy-gradient finetune pushes the quality.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Objective {
    Minimize,
    Maximize,
}

/// One row of the training log.
#[derive(Clone, Debug, PartialEq)]
pub struct LogRow {
    /// 1-based: the number of iterations done after this one.
    pub iteration: u64,
    pub loss_d: f64,
    pub loss_g: f64,
    /// Mean D(x) on the real and on the generated batch.
    pub d_real: f64,
    pub d_fake: f64,
    /// Whether the accuracy gate let the discriminator update.
    pub d_updated: bool,
    /// Mean and standard deviation of the quality over the batch (finetune only).
    pub quality_mean: Option<f64>,
    pub quality_std: Option<f64>,
    pub seconds: f64,
}

/// Both networks, both optimizers, the iteration count.
pub struct Trainer {
    pub arch: Architecture,
    pub generator: Generator,
    pub discriminator: Discriminator,
    pub adam_g: Adam,
    pub adam_d: Adam,
    pub iteration: u64,
    pub seed: u64,
    device: Device,
}

/// The policy-gradient weights of the spec: wᵢ = clip(1 ∓ zᵢ, 0, 2) with zᵢ the standardized
/// quality (population std), all 1 when the std is 0.
pub fn pg_weights(q: &[f64], objective: Objective) -> Vec<f64> {
    let (mean, std) = mean_std(q);
    if std == 0.0 || !std.is_finite() {
        return vec![1.0; q.len()];
    }
    q.iter()
        .map(|&v| {
            let z = (v - mean) / std;
            let w = match objective {
                Objective::Minimize => 1.0 - z,
                Objective::Maximize => 1.0 + z,
            };
            w.clamp(0.0, 2.0)
        })
        .collect()
}

/// Mean and population standard deviation.
pub fn mean_std(q: &[f64]) -> (f64, f64) {
    let n = q.len().max(1) as f64;
    let mean = q.iter().sum::<f64>() / n;
    let var = q.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

fn scalar(t: &Tensor) -> Result<f64> {
    Ok(t.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?)
}

impl Trainer {
    /// Fresh networks initialized from `seed`.
    pub fn new(
        arch: Architecture,
        seed: u64,
        config: &TrainConfig,
        device: Device,
    ) -> Result<Self> {
        arch.check().map_err(GanError::Architecture)?;
        let generator = Generator::new(&arch, seed, &device)?;
        let discriminator = Discriminator::new(&arch, seed, &device)?;
        let adam_g = Adam::new(generator.vars.clone(), AdamConfig::gan(config.lr_g))?;
        let adam_d = Adam::new(discriminator.vars.clone(), AdamConfig::gan(config.lr_d))?;
        Ok(Self { arch, generator, discriminator, adam_g, adam_d, iteration: 0, seed, device })
    }

    /// The state of `checkpoint`, continued with this run's `seed` and `config`.
    pub fn from_checkpoint(
        ck: &Checkpoint,
        seed: u64,
        config: &TrainConfig,
        device: Device,
    ) -> Result<Self> {
        let mut t = Self::new(ck.architecture.clone(), seed, config, device)?;
        t.load(ck)?;
        Ok(t)
    }

    /// Replaces the whole state (weights, batch-norm statistics, Adam moments and steps,
    /// iteration) by that of `ck`, keeping this trainer's seed, learning rates and device. On an
    /// error (another architecture, a missing or misshapen tensor) the trainer is unchanged.
    pub fn restore(&mut self, ck: &Checkpoint) -> Result<()> {
        if ck.architecture != self.arch {
            return Err(GanError::Checkpoint(format!(
                "its architecture {:?} is not this run's {:?}",
                ck.architecture, self.arch
            )));
        }
        let config = TrainConfig::default();
        let mut t = Self::new(self.arch.clone(), self.seed, &config, self.device.clone())?;
        t.load(ck)?;
        t.adam_g.config = self.adam_g.config;
        t.adam_d.config = self.adam_d.config;
        *self = t;
        Ok(())
    }

    /// Sets every tensor, step count and the iteration from `ck` (of this architecture).
    fn load(&mut self, ck: &Checkpoint) -> Result<()> {
        let device = self.device.clone();
        let get =
            |name: &str, want: &[usize]| take(&ck.tensors, name, want, &device, "the architecture");
        for (name, var) in self.generator.vars.iter().chain(&self.discriminator.vars) {
            var.set(&get(name, var.as_tensor().dims())?)?;
        }
        for (name, buf) in self.generator.buffers() {
            let v = get(&name, buf.dims())?;
            self.generator.set_buffer(&name, v);
        }
        for (name, buf) in self.discriminator.buffers() {
            let v = get(&name, buf.dims())?;
            self.discriminator.set_buffer(&name, v);
        }
        self.adam_g.load_moments(&ck.tensors, "the architecture")?;
        self.adam_d.load_moments(&ck.tensors, "the architecture")?;
        self.adam_g.step = ck.generator_steps;
        self.adam_d.step = ck.discriminator_steps;
        self.iteration = ck.iteration;
        Ok(())
    }

    /// The learning rates of `config` (a resumed run may change them).
    pub fn set_config(&mut self, config: &TrainConfig) {
        self.adam_g.config = AdamConfig::gan(config.lr_g);
        self.adam_d.config = AdamConfig::gan(config.lr_d);
    }

    pub fn checkpoint(&self) -> Result<Checkpoint> {
        let mut tensors = BTreeMap::new();
        for (name, var) in self.vars() {
            put(&mut tensors, name.clone(), var.as_tensor())?;
        }
        for (name, buf) in self.generator.buffers().into_iter().chain(self.discriminator.buffers())
        {
            put(&mut tensors, name, &buf)?;
        }
        self.adam_g.save_moments(&mut tensors)?;
        self.adam_d.save_moments(&mut tensors)?;
        Ok(Checkpoint {
            architecture: self.arch.clone(),
            iteration: self.iteration,
            seed: self.seed,
            generator_steps: self.adam_g.step,
            discriminator_steps: self.adam_d.step,
            tensors,
        })
    }

    fn noise(&self, stream: &str, index: u64, n: usize) -> Result<Tensor> {
        let z = rng::uniform_pm1(&mut rng::stream(self.seed, stream, index), n * self.arch.z_dim);
        Ok(Tensor::from_vec(z, (n, self.arch.z_dim), &self.device)?)
    }

    fn real_batch(&self, data: &Dataset, m: usize) -> Result<Tensor> {
        if data.resolution() != self.arch.resolution {
            return Err(GanError::Data(format!(
                "the voxels are {}³ but the model is {}³",
                data.resolution(),
                self.arch.resolution
            )));
        }
        let idx =
            rng::batch_indices(&mut rng::stream(self.seed, "batch", self.iteration), data.len(), m);
        let r = self.arch.resolution;
        Ok(Tensor::from_vec(data.batch(&idx), (m, 1, r, r, r), &self.device)?)
    }

    fn check(&self, v: f64, what: &'static str) -> Result<f64> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(GanError::NonFinite { what, iteration: self.iteration + 1 })
        }
    }

    /// The discriminator's half of an iteration: loss, mean outputs, gated update.
    fn d_step(
        &mut self,
        real: &Tensor,
        fake: &Tensor,
        config: &TrainConfig,
    ) -> Result<(f64, f64, f64, bool)> {
        let lr = self.discriminator.forward(real, Mode::Train, false)?;
        let lf = self.discriminator.forward(fake, Mode::Train, false)?;
        let loss = (bce_with_logits(&lr, config.real_label)? + bce_with_logits(&lf, 0.0)?)?;
        let loss_v = self.check(scalar(&loss)?, "discriminator loss")?;
        let pr = candle_nn::ops::sigmoid(&lr)?.to_vec1::<f32>()?;
        let pf = candle_nn::ops::sigmoid(&lf)?.to_vec1::<f32>()?;
        let m = pr.len() as f64;
        let correct =
            pr.iter().filter(|&&p| p > 0.5).count() + pf.iter().filter(|&&p| p < 0.5).count();
        let accuracy = correct as f64 / (2.0 * m);
        let d_real = pr.iter().map(|&p| p as f64).sum::<f64>() / m;
        let d_fake = pf.iter().map(|&p| p as f64).sum::<f64>() / m;
        let update = accuracy < config.d_accuracy_gate;
        if update {
            let grads = loss.backward()?;
            self.adam_d.step(&grads)?;
        }
        Ok((loss_v, d_real, d_fake, update))
    }

    /// One plain training iteration: D step on a real and a generated batch (gated), then the
    /// non-saturating G step.
    pub fn train_step(&mut self, data: &Dataset, config: &TrainConfig) -> Result<LogRow> {
        let start = Instant::now();
        let m = config.batch_size;
        let z = self.noise("noise", self.iteration, m)?;
        let real = self.real_batch(data, m)?;
        let fake = self.generator.forward(&z, Mode::Train)?;
        let (loss_d, d_real, d_fake, d_updated) = self.d_step(&real, &fake.detach(), config)?;
        let lg = self.discriminator.forward(&fake, Mode::Train, true)?;
        let loss = bce_with_logits(&lg, 1.0)?;
        let loss_g = self.check(scalar(&loss)?, "generator loss")?;
        let grads = loss.backward()?;
        self.adam_g.step(&grads)?;
        self.iteration += 1;
        Ok(LogRow {
            iteration: self.iteration,
            loss_d,
            loss_g,
            d_real,
            d_fake,
            d_updated,
            quality_mean: None,
            quality_std: None,
            seconds: start.elapsed().as_secs_f64(),
        })
    }

    /// One iteration of the paper's Algorithm 1: generate, score each object with `quality`
    /// (in parallel over the batch, on host densities of `res³` values), update G with the
    /// quality-weighted loss −(1/m) Σ wᵢ log D(G(zᵢ)), then D as in plain training.
    /// `quality(iteration, index in batch, densities)` scores one object.
    pub fn pg_step<Q>(
        &mut self,
        data: &Dataset,
        config: &TrainConfig,
        objective: Objective,
        quality: &Q,
    ) -> Result<LogRow>
    where
        Q: Fn(u64, usize, &[f32]) -> f64 + Sync,
    {
        let start = Instant::now();
        let m = config.batch_size;
        let z = self.noise("noise", self.iteration, m)?;
        let real = self.real_batch(data, m)?;
        let fake = self.generator.forward(&z, Mode::Train)?;
        let host = fake.flatten_all()?.to_vec1::<f32>()?;
        let per = self.arch.resolution.pow(3);
        let it = self.iteration;
        let q: Vec<f64> =
            host.par_chunks(per).enumerate().map(|(i, x)| quality(it, i, x)).collect();
        let (q_mean, q_std) = mean_std(&q);
        let w = pg_weights(&q, objective);
        let w = Tensor::from_vec(w.iter().map(|&v| v as f32).collect::<Vec<_>>(), m, &self.device)?;
        let lg = self.discriminator.forward(&fake, Mode::Train, true)?;
        let loss = weighted_neg_log_sigmoid(&lg, &w)?;
        let loss_g = self.check(scalar(&loss)?, "generator loss")?;
        let grads = loss.backward()?;
        self.adam_g.step(&grads)?;
        let (loss_d, d_real, d_fake, d_updated) = self.d_step(&real, &fake.detach(), config)?;
        self.iteration += 1;
        Ok(LogRow {
            iteration: self.iteration,
            loss_d,
            loss_g,
            d_real,
            d_fake,
            d_updated,
            quality_mean: Some(q_mean),
            quality_std: Some(q_std),
            seconds: start.elapsed().as_secs_f64(),
        })
    }

    /// `count` objects from the generator in evaluation mode, `batch` at a time; object i's
    /// noise is the stream `("sample", i)` of `seed`, so the objects do not depend on `batch`.
    /// Returns `count·res³` densities.
    pub fn sample(&mut self, count: usize, batch: usize, seed: u64) -> Result<Vec<f32>> {
        self.sample_range(0, count, batch, seed)
    }

    /// Objects `first … first + count − 1` of [`Trainer::sample`].
    pub fn sample_range(
        &mut self,
        first: usize,
        count: usize,
        batch: usize,
        seed: u64,
    ) -> Result<Vec<f32>> {
        let zd = self.arch.z_dim;
        let mut out = Vec::with_capacity(count * self.arch.resolution.pow(3));
        let end = first + count;
        let mut start = first;
        while start < end {
            let n = batch.max(1).min(end - start);
            let mut z = Vec::with_capacity(n * zd);
            for i in start..start + n {
                z.extend(rng::uniform_pm1(&mut rng::stream(seed, "sample", i as u64), zd));
            }
            let z = Tensor::from_vec(z, (n, zd), &self.device)?;
            let x = self.generator.forward(&z, Mode::Eval)?;
            out.extend(x.flatten_all()?.to_vec1::<f32>()?);
            start += n;
        }
        if let Some(i) = out.iter().position(|v| !v.is_finite()) {
            return Err(GanError::Data(format!(
                "the generator produced a non-finite density in object {}",
                first + i / self.arch.resolution.pow(3)
            )));
        }
        Ok(out)
    }

    /// Every learned variable with its name (generator first).
    pub fn vars(&self) -> impl Iterator<Item = &(String, Var)> {
        self.generator.vars.iter().chain(&self.discriminator.vars)
    }
}
