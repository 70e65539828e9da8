//! The VAE-GAN's checkpoint: safetensors of format `pipeline-vaegan/1` through
//! `train::checkpoint::write_training` — every variable by name, both optimizers' moments
//! (`adam.m.*`, `adam.v.*`), batch-norm running statistics (`<layer>.bn.running_mean`,
//! `.running_var`) and spectral-norm vectors (`<layer>.sn.u`); the metadata holds the
//! configuration, the progress and the Fisher multipliers (`fisher.lambda`, exact as f64 bits).
//! Restoring from it continues a run to the same bytes as an uninterrupted one.

use candle_core::{Device, Tensor};
use train::checkpoint::{self, Progress, Tensors};

use super::{Gan, VaeGan, VaeGanConfig};

pub const FORMAT: &str = "pipeline-vaegan/1";

impl VaeGanConfig {
    /// The configuration as the checkpoint's `architecture` JSON.
    pub fn to_json(&self) -> String {
        serde_json::json!({
            "resolution": self.resolution,
            "width": self.width,
            "latent": self.latent,
            "objects": self.objects,
            "colours": self.colours,
            "gan": self.gan.name(),
            "kl": self.kl,
            "cycle": self.cycle,
            "adv": self.adv,
            "feature_matching": self.feature_matching,
        })
        .to_string()
    }

    pub fn from_json(text: &str) -> Result<Self, String> {
        let v: serde_json::Value = serde_json::from_str(text).map_err(|e| e.to_string())?;
        let f = |k: &str| v[k].as_f64().ok_or_else(|| format!("architecture: `{k}` is missing"));
        let u = |k: &str| f(k).map(|x| x as usize);
        let name = v["gan"].as_str().ok_or("architecture: `gan` is missing")?;
        let gan = Gan::parse(name).ok_or_else(|| format!("architecture: unknown gan `{name}`"))?;
        Ok(Self {
            resolution: u("resolution")?,
            width: f("width")?,
            latent: u("latent")?,
            objects: u("objects")?,
            colours: u("colours")?,
            gan,
            kl: f("kl")?,
            cycle: f("cycle")?,
            adv: f("adv")?,
            feature_matching: f("feature_matching")?,
        })
    }
}

impl Gan {
    pub const ALL: [Gan; 7] =
        [Gan::Acgan, Gan::Sngan, Gan::Sagan, Gan::WganGp, Gan::Dragan, Gan::Cramer, Gan::Fisher];

    pub fn parse(name: &str) -> Option<Gan> {
        Gan::ALL.into_iter().find(|g| g.name() == name)
    }
}

impl VaeGan {
    /// The whole training state as bytes.
    pub fn to_bytes(&self) -> train::Result<Vec<u8>> {
        let mut tensors = Tensors::new();
        for (name, var) in self.vars() {
            checkpoint::put(&mut tensors, name.clone(), var.as_tensor())?;
        }
        self.opt_eg.save_moments(&mut tensors)?;
        self.opt_d.save_moments(&mut tensors)?;
        for layer in self.layers() {
            if let Some(bn) = &layer.bn {
                checkpoint::put(
                    &mut tensors,
                    format!("{}.bn.running_mean", layer.name),
                    &bn.running_mean,
                )?;
                checkpoint::put(
                    &mut tensors,
                    format!("{}.bn.running_var", layer.name),
                    &bn.running_var,
                )?;
            }
            if let Some(sn) = &layer.sn {
                checkpoint::put(&mut tensors, format!("{}.sn.u", layer.name), &sn.u)?;
            }
        }
        let progress = Progress {
            iteration: self.step,
            seed: self.seed,
            generator_steps: self.opt_eg.step,
            discriminator_steps: self.opt_d.step,
        };
        let lambda = self.fisher_lambda.map(|l| l.to_bits().to_string()).join(",");
        checkpoint::write_training(
            &tensors,
            FORMAT,
            self.config.to_json(),
            &progress,
            &[("fisher.lambda", lambda)],
        )
    }

    /// A model from a checkpoint's bytes, on `device`.
    pub fn from_bytes(bytes: &[u8], device: &Device) -> train::Result<Self> {
        let (_, meta, progress) =
            checkpoint::read_training(bytes, FORMAT, " (not a VAE-GAN checkpoint)")?;
        let config = VaeGanConfig::from_json(checkpoint::meta(&meta, "architecture")?)
            .map_err(train::Error::Checkpoint)?;
        let mut m = VaeGan::new(config, progress.seed, device)?;
        m.restore(bytes)?;
        Ok(m)
    }

    /// Replaces the state by the checkpoint's, which must be of this configuration; on an
    /// error the model is unchanged.
    pub fn restore(&mut self, bytes: &[u8]) -> train::Result<()> {
        let (tensors, meta, progress) =
            checkpoint::read_training(bytes, FORMAT, " (not a VAE-GAN checkpoint)")?;
        let config = VaeGanConfig::from_json(checkpoint::meta(&meta, "architecture")?)
            .map_err(train::Error::Checkpoint)?;
        if config != self.config {
            return Err(train::Error::Checkpoint(format!(
                "the checkpoint's configuration {} differs from this run's {}",
                config.to_json(),
                self.config.to_json()
            )));
        }
        let lambda: Vec<f64> = checkpoint::meta(&meta, "fisher.lambda")?
            .split(',')
            .map(|b| b.parse::<u64>().map(f64::from_bits))
            .collect::<Result<_, _>>()
            .map_err(|e| train::Error::Checkpoint(format!("fisher.lambda: {e}")))?;
        let [l0, l1] = lambda[..] else {
            return Err(train::Error::Checkpoint("fisher.lambda needs two values".into()));
        };
        // Read everything before changing anything.
        let what = "this configuration";
        let vars: Vec<(candle_core::Var, Tensor)> = self
            .vars()
            .into_iter()
            .map(|(name, var)| {
                let t = checkpoint::take(&tensors, name, var.dims(), var.device(), what)?;
                Ok((var.clone(), t))
            })
            .collect::<train::Result<_>>()?;
        let mut buffers = Vec::new();
        for layer in self.layers_mut() {
            let dev = layer.weight.device().clone();
            if let Some(bn) = &layer.bn {
                let c = bn.running_mean.dims().to_vec();
                buffers.push((
                    layer.name.clone(),
                    Some(checkpoint::take(
                        &tensors,
                        &format!("{}.bn.running_mean", layer.name),
                        &c,
                        &dev,
                        what,
                    )?),
                    Some(checkpoint::take(
                        &tensors,
                        &format!("{}.bn.running_var", layer.name),
                        &c,
                        &dev,
                        what,
                    )?),
                    None,
                ));
            }
            if let Some(sn) = &layer.sn {
                let u = checkpoint::take(
                    &tensors,
                    &format!("{}.sn.u", layer.name),
                    sn.u.dims(),
                    &dev,
                    what,
                )?;
                buffers.push((layer.name.clone(), None, None, Some(u)));
            }
        }
        // Scratch optimizers over the same variables take the moments first.
        let mut eg = train::Adam::new(self.opt_eg.vars.clone(), self.opt_eg.config)?;
        let mut d = train::Adam::new(self.opt_d.vars.clone(), self.opt_d.config)?;
        eg.load_moments(&tensors, what)?;
        d.load_moments(&tensors, what)?;
        for (var, t) in vars {
            var.set(&t)?;
        }
        let mut layers = self.layers_mut();
        for (name, mean, var, u) in buffers {
            let layer = layers.iter_mut().find(|l| l.name == name).expect("a layer of this model");
            if let (Some(bn), Some(mean), Some(var)) = (&mut layer.bn, mean, var) {
                bn.running_mean = mean;
                bn.running_var = var;
            }
            if let (Some(sn), Some(u)) = (&mut layer.sn, u) {
                sn.u = u;
            }
        }
        self.opt_eg.moments = eg.moments;
        self.opt_d.moments = d.moments;
        self.opt_eg.step = progress.generator_steps;
        self.opt_d.step = progress.discriminator_steps;
        self.step = progress.iteration;
        self.fisher_lambda = [l0, l1];
        Ok(())
    }

    /// Every layer of the three networks.
    pub fn layers(&self) -> Vec<&super::layers::Layer> {
        let mut all = self.encoder.layers();
        all.extend(self.generator.layers());
        all.extend(self.discriminator.layers());
        all
    }

    pub fn layers_mut(&mut self) -> Vec<&mut super::layers::Layer> {
        let mut all = self.encoder.layers_mut();
        all.extend(self.generator.layers_mut());
        all.extend(self.discriminator.layers_mut());
        all
    }
}
