//! Training (`train_gan`) and sampling on a [`Trainer`] that holds both networks and their
//! optimizers; the policy-gradient finetune (`pg_finetune`, the paper's Algorithm 1) is its
//! other iteration, in [`crate::pg`].
//!
//! Iteration k (counted from the start of training, so a resumed run continues the streams)
//! draws its noise from the stream `("noise", k)` and its real batch from `("batch", k)` of the
//! stage seed; nothing else is random, so N iterations, a checkpoint, and N more equal 2N
//! straight.

use std::collections::BTreeMap;
use std::time::Instant;

use candle_core::{Device, Tensor, Var};

use train::checkpoint::{put, take};
use train::loss::{bce_with_logits, weighted_bce_with_logits};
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
    /// Whether the discriminator updated (the accuracy gate, when there is one, let it).
    pub d_updated: bool,
    /// Mean and standard deviation of the quality over the batch (finetune only).
    pub quality_mean: Option<f64>,
    pub quality_std: Option<f64>,
    /// Finetune only: Pearson's correlation of D(G(z)) with the quality over the batch (`None`
    /// when either has no spread).
    pub quality_d_corr: Option<f64>,
    /// Finetune only: (Σw)²/Σw² of the generator's weights.
    pub effective_batch: Option<f64>,
    /// Finetune only: the mean generator weight.
    pub weight_mean: Option<f64>,
    /// Finetune with a surrogate: the correlation of its prediction with the quality, before it
    /// trained on the batch.
    pub surrogate_corr: Option<f64>,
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
    pub(crate) device: Device,
}

/// Mean and population standard deviation.
pub fn mean_std(q: &[f64]) -> (f64, f64) {
    let n = q.len().max(1) as f64;
    let mean = q.iter().sum::<f64>() / n;
    let var = q.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

pub(crate) fn scalar(t: &Tensor) -> Result<f64> {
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

    pub(crate) fn noise(&self, stream: &str, index: u64, n: usize) -> Result<Tensor> {
        let z = rng::uniform_pm1(&mut rng::stream(self.seed, stream, index), n * self.arch.z_dim);
        Ok(Tensor::from_vec(z, (n, self.arch.z_dim), &self.device)?)
    }

    pub(crate) fn real_batch(&self, data: &Dataset, m: usize) -> Result<Tensor> {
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

    pub(crate) fn check(&self, v: f64, what: &'static str) -> Result<f64> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(GanError::NonFinite { what, iteration: self.iteration + 1 })
        }
    }

    /// The discriminator's half of an iteration: loss, mean outputs, the update (only while
    /// the batch accuracy is below the configuration's gate when `gated`). `real_w` and
    /// `fake_w` weight the terms of the real and the generated objects per object (`pg.md`
    /// §3); `None` is the unweighted mean.
    pub(crate) fn d_step(
        &mut self,
        real: &Tensor,
        fake: &Tensor,
        config: &TrainConfig,
        gated: bool,
        real_w: Option<&Tensor>,
        fake_w: Option<&Tensor>,
    ) -> Result<(f64, f64, f64, bool)> {
        let lr = self.discriminator.forward(real, Mode::Train, false)?;
        let lf = self.discriminator.forward(fake, Mode::Train, false)?;
        let term = |l: &Tensor, target: f64, w: Option<&Tensor>| match w {
            Some(w) => weighted_bce_with_logits(l, target, w),
            None => bce_with_logits(l, target),
        };
        let loss = (term(&lr, config.real_label, real_w)? + term(&lf, 0.0, fake_w)?)?;
        let loss_v = self.check(scalar(&loss)?, "discriminator loss")?;
        let pr = candle_nn::ops::sigmoid(&lr)?.to_vec1::<f32>()?;
        let pf = candle_nn::ops::sigmoid(&lf)?.to_vec1::<f32>()?;
        let m = pr.len() as f64;
        let correct =
            pr.iter().filter(|&&p| p > 0.5).count() + pf.iter().filter(|&&p| p < 0.5).count();
        let accuracy = correct as f64 / (2.0 * m);
        let d_real = pr.iter().map(|&p| p as f64).sum::<f64>() / m;
        let d_fake = pf.iter().map(|&p| p as f64).sum::<f64>() / m;
        let update = !gated || accuracy < config.d_accuracy_gate;
        if update {
            let grads = loss.backward()?;
            self.adam_d.step(&grads)?;
        }
        Ok((loss_v, d_real, d_fake, update))
    }

    /// One plain training iteration: D step on a real and a generated batch (gated), then the
    /// non-saturating G step.
    pub fn train_step(&mut self, data: &Dataset, config: &TrainConfig) -> Result<LogRow> {
        let m = config.batch_size;
        let z = self.noise("noise", self.iteration, m)?;
        let real = self.real_batch(data, m)?;
        self.train_step_on(&z, &real, config)
    }

    /// [`Trainer::train_step`] on a given noise batch `z` (m, z_dim) and real batch `real`
    /// (m, 1, r, r, r) instead of the iteration's draws (for fixtures made by other frameworks).
    pub fn train_step_on(
        &mut self,
        z: &Tensor,
        real: &Tensor,
        config: &TrainConfig,
    ) -> Result<LogRow> {
        let start = Instant::now();
        let (z, real) = (z.clone(), real.clone());
        let fake = self.generator.forward(&z, Mode::Train)?;
        let (loss_d, d_real, d_fake, d_updated) =
            self.d_step(&real, &fake.detach(), config, true, None, None)?;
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
            quality_d_corr: None,
            effective_batch: None,
            weight_mean: None,
            surrogate_corr: None,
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
