//! The VAE-GAN of `specs/visuomotor.md` ("Models"): an encoder E(x, command) → z, a generator
//! G(z, command) → (masked frame, full frame) and an auxiliary-classifier discriminator with a
//! head per frame kind, trained with the spec's losses; GAN variants by [`Gan`].
//!
//! One training step on a batch (frames x, teacher-masked frames m, command one-hots c, object
//! and colour classes):
//!
//! - **D step.** Real m (masked head) and x (full head) against the reconstructions G(E(x))
//!   and prior samples G(z ~ N(0, I)), by the variant's objective ([`objective`]).
//! - **E/G step.** `λ_kl·KL(q(z|x) ‖ N(0, I))` (per latent, averaged) + `MSE(G_masked, m)` +
//!   `λ_cycle·MSE(G(E(G_full)), G.detach())` (re-encode the generated full frame, regenerate,
//!   match) + `λ_adv·` the variant's generator term on reconstructions and prior samples + `λ_fm·`
//!   feature matching (the squared difference of the batch means of D's trunk features, real
//!   against reconstructed full frames). D is frozen here ([`layers::Pass::FROZEN`]): its
//!   variables take no gradient, so the backward computes none of D's weight gradients.
//!
//! Adam with β₁ 0.9 (β₂ 0.999); lr 1e-4 for both, except `sagan`'s TTUR (D 4e-4, G 1e-4).
//! Spectral norm: D for `sngan`, D and G for `sagan`; `sagan` adds self-attention at S/4 in
//! both. The penalty variants (`wgan_gp`, `dragan`, `cramer`) estimate ‖∇D‖ by first-order
//! finite differences ([`crate::model::penalty`]): candle has no second-order gradients.

pub mod checkpoint;
pub mod data;
pub mod layers;
pub mod nets;
pub mod objective;

use candle_core::{DType, Device, Result, Tensor, Var};
use train::{Adam, AdamConfig, Init};

use layers::Pass;
use nets::{Discriminator, Encoder, Generator};
use objective::HeadBatch;

/// The GAN variant of the VAE-GAN (parameter `gan`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gan {
    Acgan,
    Sngan,
    Sagan,
    WganGp,
    Dragan,
    Cramer,
    Fisher,
}

impl Gan {
    pub fn spectral_discriminator(self) -> bool {
        matches!(self, Gan::Sngan | Gan::Sagan)
    }
    pub fn spectral_generator(self) -> bool {
        self == Gan::Sagan
    }
    pub fn attention(self) -> bool {
        self == Gan::Sagan
    }
    pub fn hinge(self) -> bool {
        matches!(self, Gan::Sngan | Gan::Sagan)
    }
    /// Learning rates of (E/G, D).
    pub fn learning_rates(self) -> (f64, f64) {
        match self {
            Gan::Sagan => (1e-4, 4e-4),
            _ => (1e-4, 1e-4),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Gan::Acgan => "acgan",
            Gan::Sngan => "sngan",
            Gan::Sagan => "sagan",
            Gan::WganGp => "wgan_gp",
            Gan::Dragan => "dragan",
            Gan::Cramer => "cramer",
            Gan::Fisher => "fisher",
        }
    }
}

/// Sizes, variant and loss weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VaeGanConfig {
    /// Frame side S (a multiple of 16; 64 in the spec).
    pub resolution: usize,
    /// Channel multiplier d (16d … 128d channels).
    pub width: f64,
    pub latent: usize,
    pub objects: usize,
    pub colours: usize,
    pub gan: Gan,
    pub kl: f64,
    pub cycle: f64,
    pub adv: f64,
    pub feature_matching: f64,
}

impl VaeGanConfig {
    /// The spec's network at width `width` for `gan`: 64×64 frames, a latent of 64, the six
    /// objects and five colours; loss weights λ_kl 0.01, λ_cycle 0.1, λ_adv 0.01, λ_fm 0.1.
    pub fn spec(gan: Gan, width: f64) -> Self {
        Self {
            resolution: 64,
            width,
            latent: 64,
            objects: 6,
            colours: 5,
            gan,
            kl: 0.01,
            cycle: 0.1,
            adv: 0.01,
            feature_matching: 0.1,
        }
    }

    /// `k·d` channels, at least 1.
    pub fn ch(&self, k: usize) -> usize {
        ((k as f64 * self.width).round() as usize).max(1)
    }

    /// Length of the command one-hots: objects then colours.
    pub fn classes(&self) -> usize {
        self.objects + self.colours
    }

    /// Why the configuration cannot be built, if it cannot.
    pub fn check(&self) -> std::result::Result<(), String> {
        if self.resolution < 16 || !self.resolution.is_multiple_of(16) {
            return Err(format!("resolution {} is not a multiple of 16", self.resolution));
        }
        if !(self.width > 0.0 && self.width.is_finite()) {
            return Err(format!("width {} is not positive", self.width));
        }
        if self.gan.attention() && self.ch(32) < 8 {
            return Err(format!(
                "sagan's self-attention needs at least 8 channels at 1/4 resolution: width {} gives {}; use width ≥ 0.25",
                self.width,
                self.ch(32)
            ));
        }
        Ok(())
    }
}

/// One batch: frames and teacher-masked frames (N, 3, S, S) in [−1, 1], the command one-hots
/// (N, objects + colours) and the object and colour classes (N) as u32, counted from 0.
pub struct Batch {
    pub frames: Tensor,
    pub masked: Tensor,
    pub one_hots: Tensor,
    pub objects: Tensor,
    pub colours: Tensor,
}

/// The losses of one step, for the log.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Losses {
    pub d: f32,
    pub kl: f32,
    pub reconstruction: f32,
    pub cycle: f32,
    pub adv: f32,
    pub feature_matching: f32,
}

/// The three networks and their optimizers.
pub struct VaeGan {
    pub config: VaeGanConfig,
    pub seed: u64,
    pub encoder: Encoder,
    pub generator: Generator,
    pub discriminator: Discriminator,
    pub opt_eg: Adam,
    pub opt_d: Adam,
    /// Steps done (the index of the next step's random streams).
    pub step: u64,
    /// The Fisher GAN's Lagrange multiplier λ, per head (0 for the other variants).
    pub fisher_lambda: [f64; 2],
}

impl VaeGan {
    pub fn new(config: VaeGanConfig, seed: u64, device: &Device) -> Result<Self> {
        config.check().map_err(candle_core::Error::msg)?;
        let mut eg = Init::new(seed, device);
        let encoder = Encoder::new(&mut eg, &config)?;
        let generator = Generator::new(&mut eg, &config)?;
        let mut d = Init::new(seed, device);
        let discriminator = Discriminator::new(&mut d, &config)?;
        let (lr_g, lr_d) = config.gan.learning_rates();
        let adam = |lr| AdamConfig { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8 };
        let opt_eg = Adam::new(eg.vars, adam(lr_g))?;
        let opt_d = Adam::new(d.vars, adam(lr_d))?;
        Ok(Self {
            config,
            seed,
            encoder,
            generator,
            discriminator,
            opt_eg,
            opt_d,
            step: 0,
            fisher_lambda: [0.0; 2],
        })
    }

    /// Standard normal draws (n, latent) from the stream `(name, step)`.
    fn normal(&self, name: &str, n: usize, like: &Tensor) -> Result<Tensor> {
        let k = self.config.latent;
        let v = train::rng::normal(
            &mut train::rng::stream(self.seed, name, self.step),
            n * k,
            0.0,
            1.0,
        );
        Tensor::from_vec(v, (n, k), like.device())?.to_dtype(like.dtype())
    }

    /// z = μ + σ·ε for the batch, with (μ, log σ).
    pub fn encode(&mut self, b: &Batch, pass: Pass) -> Result<(Tensor, Tensor, Tensor)> {
        let (mu, log_sigma) = self.encoder.forward(&b.frames, &b.one_hots, pass)?;
        let eps = self.normal("vaegan/eps", mu.dim(0)?, &mu)?;
        let z = (&mu + (log_sigma.exp()? * eps)?)?;
        Ok((z, mu, log_sigma))
    }

    /// The reconstructions of a batch's frames: the posterior mean μ of E(x, command) through
    /// G(μ, command), both in evaluation mode (batch-norm running statistics, no spectral-norm
    /// power step), as G's (N, 6, S, S) output: no noise is drawn and no state changes.
    pub fn reconstruct(&mut self, b: &Batch) -> Result<Tensor> {
        let (mu, _) = self.encoder.forward(&b.frames, &b.one_hots, Pass::EVAL)?;
        self.generator.forward(&mu, &b.one_hots, Pass::EVAL)
    }

    /// The masked and the full frame of G's output (N, 6, S, S).
    pub fn split(out: &Tensor) -> Result<(Tensor, Tensor)> {
        Ok((out.narrow(1, 0, 3)?, out.narrow(1, 3, 3)?))
    }

    /// One D step then one E/G step (see the module docs).
    pub fn train_step(&mut self, b: &Batch) -> Result<Losses> {
        let n = b.frames.dim(0)?;
        let pass = Pass::TRAIN;
        let (z, mu, log_sigma) = self.encode(b, pass)?;
        let out = self.generator.forward(&z, &b.one_hots, pass)?;
        let prior = self.normal("vaegan/prior", n, &z)?;
        let sampled = self.generator.forward(&prior, &b.one_hots, pass)?;
        let (rec_m, rec_f) = Self::split(&out)?;
        let (pri_m, pri_f) = Self::split(&sampled)?;

        // D step, on detached fakes.
        let gan = self.config.gan;
        let mut rng = train::rng::stream(self.seed, "vaegan/penalty", self.step);
        let mut d_loss = Tensor::zeros((), b.frames.dtype(), b.frames.device())?;
        let mut gaps = [0.0; 2];
        let detached = [[rec_m.detach(), pri_m.detach()], [rec_f.detach(), pri_f.detach()]];
        for (head, real) in [(0, &b.masked), (1, &b.frames)] {
            let hb = HeadBatch {
                head,
                real,
                reconstructed: &detached[head][0],
                sampled: &detached[head][1],
            };
            let lambda = self.fisher_lambda[head];
            let (loss, gap) = objective::discriminator_loss(
                gan,
                &mut self.discriminator,
                &hb,
                b,
                lambda,
                &mut rng,
            )?;
            d_loss = (d_loss + loss)?;
            gaps[head] = gap;
        }
        self.opt_d.step(&d_loss.backward()?)?;
        if gan == Gan::Fisher {
            for (lambda, gap) in self.fisher_lambda.iter_mut().zip(gaps) {
                *lambda -= objective::FISHER_RHO * gap;
            }
        }

        // E/G step.
        let c = self.config;
        let kl = kl_divergence(&mu, &log_sigma)?;
        let reconstruction = mse(&rec_m, &b.masked)?;
        let (mu2, _) = self.encoder.forward(&rec_f, &b.one_hots, pass)?;
        let again = self.generator.forward(&mu2, &b.one_hots, pass)?;
        let cycle = mse(&again, &out.detach())?;
        let mut adv = Tensor::zeros((), b.frames.dtype(), b.frames.device())?;
        let mut fm = Tensor::zeros((), b.frames.dtype(), b.frames.device())?;
        for (head, [rec, pri], real) in
            [(0, [&rec_m, &pri_m], &b.masked), (1, [&rec_f, &pri_f], &b.frames)]
        {
            for (i, (fake, other)) in [(rec, pri), (pri, rec)].into_iter().enumerate() {
                let (loss, j) = objective::generator_loss(
                    gan,
                    &mut self.discriminator,
                    head,
                    fake,
                    other,
                    real,
                    b,
                )?;
                adv = (adv + (loss * 0.5)?)?;
                if head == 1 && i == 0 {
                    let r = self.discriminator.forward(real, head, Pass::FROZEN)?;
                    fm = feature_matching(&r.features.detach(), &j.features)?;
                }
            }
        }
        let eg_loss = ((&kl * c.kl)?
            + &reconstruction
            + (&cycle * c.cycle)?
            + (&adv * c.adv)?
            + (&fm * c.feature_matching)?)?;
        self.opt_eg.step(&eg_loss.backward()?)?;
        self.step += 1;
        let s = |t: &Tensor| t.to_dtype(DType::F32)?.to_scalar::<f32>();
        Ok(Losses {
            d: s(&d_loss)?,
            kl: s(&kl)?,
            reconstruction: s(&reconstruction)?,
            cycle: s(&cycle)?,
            adv: s(&adv)?,
            feature_matching: s(&fm)?,
        })
    }

    /// Every trained variable, E and G first, then D.
    pub fn vars(&self) -> Vec<&(String, Var)> {
        self.opt_eg.vars.iter().chain(&self.opt_d.vars).collect()
    }
}

/// KL(N(μ, σ²) ‖ N(0, 1)) per latent value, averaged over batch and latent:
/// `0.5·(μ² + σ² − 1) − log σ`.
pub fn kl_divergence(mu: &Tensor, log_sigma: &Tensor) -> Result<Tensor> {
    let var = (log_sigma * 2.0)?.exp()?;
    (((mu.sqr()? + var)? - 1.0)? * 0.5 - log_sigma)?.mean_all()
}

pub fn mse(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    (a - b)?.sqr()?.mean_all()
}

/// Squared difference of the batch means of two feature maps, averaged over features.
pub fn feature_matching(real: &Tensor, fake: &Tensor) -> Result<Tensor> {
    (real.mean(0)? - fake.mean(0)?)?.sqr()?.mean_all()
}

#[cfg(test)]
mod tests;
