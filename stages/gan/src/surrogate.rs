//! A learned surrogate of a black-box quality (`pg.md` §5): a small 3-D convolutional net on
//! density grids, trained online on the scores of the batches it is shown.
//!
//! Layers: for each width cᵢ a convolution of kernel 4, stride 2, padding 1 (the `conv3d` op of
//! the discriminator) plus a bias, LeakyReLU(0.2); then the mean over the remaining voxels and a
//! linear read-out to one number. Weights are drawn from the stage seed by name
//! (`surrogate.conv{i}.weight` ~ N(0, 1/fan_in), biases 0, `surrogate.fc.weight` 0, so an
//! untrained surrogate predicts the targets' mean). Targets are standardized by the mean and std
//! of the first batch it trains on; the loss is their mean squared error; Adam (β = 0.9, 0.999).

use candle_core::{DType, Device, Tensor, Var};
use conv3d::conv3d;
use train::checkpoint::{self, Metadata, Tensors};
use train::{Adam, AdamConfig, Init};

use crate::model::DOWN;
use crate::{GanError, Result};

/// The surrogate's size and optimizer.
#[derive(Clone, Debug, PartialEq)]
pub struct SurrogateConfig {
    /// Channels of each convolution (each halves the resolution).
    pub widths: Vec<usize>,
    /// Adam learning rate.
    pub lr: f64,
    /// Adam steps on each batch it is shown.
    pub steps: usize,
}

impl Default for SurrogateConfig {
    fn default() -> Self {
        Self { widths: vec![8, 16], lr: 3e-3, steps: 2 }
    }
}

/// The net, its optimizer and its target standardization.
pub struct Surrogate {
    config: SurrogateConfig,
    resolution: usize,
    /// Per layer: weight (Cout, Cin, 4, 4, 4) and bias (Cout); then the read-out.
    layers: Vec<(Var, Var)>,
    fc_w: Var,
    fc_b: Var,
    adam: Adam,
    /// Mean and std of the first batch's targets.
    target: Option<(f64, f64)>,
    /// Batches trained on.
    batches: u64,
}

const KERNEL: usize = 4;

impl Surrogate {
    /// A fresh surrogate for `resolution`³ grids, initialized from `seed`.
    pub fn new(
        config: &SurrogateConfig,
        resolution: usize,
        seed: u64,
        device: &Device,
    ) -> Result<Self> {
        if config.widths.is_empty() || config.widths.contains(&0) {
            return Err(GanError::Architecture("surrogate widths must be positive".into()));
        }
        if resolution >> config.widths.len() == 0
            || !resolution.is_multiple_of(1 << config.widths.len())
        {
            return Err(GanError::Architecture(format!(
                "{} surrogate layers halve {resolution}³ below one voxel",
                config.widths.len()
            )));
        }
        let mut init = Init::new(seed, device);
        let mut layers = Vec::new();
        let mut cin = 1;
        for (i, &c) in config.widths.iter().enumerate() {
            let fan_in = (cin * KERNEL.pow(3)) as f32;
            let w = init.normal(
                &format!("surrogate.conv{}.weight", i + 1),
                &[c, cin, KERNEL, KERNEL, KERNEL],
                0.0,
                fan_in.powf(-0.5),
            )?;
            let b = init.constant(&format!("surrogate.conv{}.bias", i + 1), &[c], 0.0)?;
            layers.push((w, b));
            cin = c;
        }
        let fc_w = init.constant("surrogate.fc.weight", &[1, cin], 0.0)?;
        let fc_b = init.constant("surrogate.fc.bias", &[1], 0.0)?;
        let adam = Adam::new(
            init.vars,
            AdamConfig { lr: config.lr, beta1: 0.9, beta2: 0.999, eps: 1e-8 },
        )?;
        Ok(Self {
            config: config.clone(),
            resolution,
            layers,
            fc_w,
            fc_b,
            adam,
            target: None,
            batches: 0,
        })
    }

    /// Batches trained on so far.
    pub fn batches(&self) -> u64 {
        self.batches
    }

    /// Whether it has trained on at least one batch.
    pub fn trained(&self) -> bool {
        self.batches > 0
    }

    /// The learned parameters in order (per layer weight and bias, then the read-out).
    fn params(&self) -> Vec<Tensor> {
        let mut p = Vec::new();
        for (w, b) in &self.layers {
            p.push(w.as_tensor().clone());
            p.push(b.as_tensor().clone());
        }
        p.push(self.fc_w.as_tensor().clone());
        p.push(self.fc_b.as_tensor().clone());
        p
    }

    /// Standardized predictions for `x` (N, 1, r, r, r) → (N).
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(forward_with(&self.params(), x)?)
    }

    /// Predictions in the targets' units, one per object of `x` (N, 1, r, r, r) or (N, r³).
    pub fn predict(&self, x: &Tensor) -> Result<Vec<f64>> {
        let x = self.shaped(x)?;
        let (mean, std) = self.target.unwrap_or((0.0, 1.0));
        let y = self.forward(&x)?.to_dtype(DType::F64)?.to_vec1::<f64>()?;
        Ok(y.into_iter().map(|v| mean + std * v).collect())
    }

    /// `steps` Adam steps on the mean squared error of the predictions of `x` against `q`.
    pub fn train(&mut self, x: &Tensor, q: &[f64]) -> Result<()> {
        let x = self.shaped(x)?;
        let (mean, std) = *self.target.get_or_insert_with(|| {
            let (m, s) = crate::trainer::mean_std(q);
            (m, if s > 0.0 && s.is_finite() { s } else { 1.0 })
        });
        let t: Vec<f32> = q.iter().map(|&v| ((v - mean) / std) as f32).collect();
        let t = Tensor::from_vec(t, q.len(), x.device())?;
        for _ in 0..self.config.steps {
            let loss = mse(&self.forward(&x)?, &t)?;
            let v = loss.to_scalar::<f32>()?;
            if !v.is_finite() {
                return Err(GanError::NonFinite {
                    what: "surrogate loss",
                    iteration: self.batches + 1,
                });
            }
            let grads = loss.backward()?;
            self.adam.step(&grads)?;
        }
        self.batches += 1;
        Ok(())
    }

    fn shaped(&self, x: &Tensor) -> Result<Tensor> {
        let r = self.resolution;
        let n = x.elem_count() / (r * r * r);
        Ok(x.reshape((n, 1, r, r, r))?.detach())
    }

    /// Adds the surrogate's state to `tensors` and `meta` (names under `surrogate.`).
    pub fn save(&self, tensors: &mut Tensors, meta: &mut Metadata) -> Result<()> {
        for (name, var) in &self.adam.vars {
            checkpoint::put(tensors, name.clone(), var.as_tensor())?;
        }
        self.adam.save_moments(tensors)?;
        meta.insert("surrogate.adam.step".into(), self.adam.step.to_string());
        meta.insert("surrogate.batches".into(), self.batches.to_string());
        if let Some((m, s)) = self.target {
            meta.insert(
                "surrogate.target".into(),
                format!("{:016x} {:016x}", m.to_bits(), s.to_bits()),
            );
        }
        Ok(())
    }

    /// Restores what [`Surrogate::save`] wrote into a surrogate of the same configuration.
    pub fn load(&mut self, tensors: &Tensors, meta: &Metadata) -> Result<()> {
        for (name, var) in &self.adam.vars {
            let dims = var.as_tensor().dims().to_vec();
            var.set(&checkpoint::take(
                tensors,
                name,
                &dims,
                var.as_tensor().device(),
                "the surrogate",
            )?)?;
        }
        self.adam.load_moments(tensors, "the surrogate")?;
        self.adam.step = checkpoint::meta_u64(meta, "surrogate.adam.step")?;
        self.batches = checkpoint::meta_u64(meta, "surrogate.batches")?;
        self.target = match meta.get("surrogate.target") {
            None => None,
            Some(text) => {
                let [m, s] = crate::pg::parse_bits::<2>(text, "surrogate.target")?;
                Some((m, s))
            }
        };
        Ok(())
    }
}

/// The mean squared error.
pub fn mse(pred: &Tensor, target: &Tensor) -> candle_core::Result<Tensor> {
    (pred - target)?.sqr()?.mean_all()
}

/// The surrogate's forward pass on explicit parameters (per layer weight and bias, then the
/// read-out weight and bias) of any float dtype: the net itself, and the finite-difference
/// tests' f64 copy of it.
pub fn forward_with(params: &[Tensor], x: &Tensor) -> candle_core::Result<Tensor> {
    let layers = (params.len() - 2) / 2;
    let mut h = x.clone();
    for l in 0..layers {
        let (w, b) = (&params[2 * l], &params[2 * l + 1]);
        h = conv3d(&h, w, DOWN)?;
        let c = b.elem_count();
        h = h.broadcast_add(&b.reshape((1, c, 1, 1, 1))?)?;
        let pos = h.relu()?;
        h = (&pos + ((&h - &pos)? * 0.2)?)?;
    }
    let pooled = h.flatten_from(2)?.mean(2)?;
    let (fc_w, fc_b) = (&params[params.len() - 2], &params[params.len() - 1]);
    pooled.matmul(&fc_w.t()?)?.broadcast_add(fc_b)?.flatten_all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    /// Random boxes of random density in `res`³ grids, and their occupied fraction (> 0.5).
    fn boxes(n: usize, res: usize, seed: u64) -> (Tensor, Vec<f64>) {
        let mut r = train::rng::stream(seed, "boxes", 0);
        let mut values = Vec::with_capacity(n * res.pow(3));
        let mut q = Vec::with_capacity(n);
        for _ in 0..n {
            let lo: [usize; 3] = std::array::from_fn(|_| r.random_range(0..res / 2));
            let hi: [usize; 3] = std::array::from_fn(|k| r.random_range(lo[k] + 1..=res));
            let fill = r.random_range(0.6..1.0f32);
            let mut occupied = 0;
            for z in 0..res {
                for y in 0..res {
                    for x in 0..res {
                        let p = [x, y, z];
                        let inside = (0..3).all(|k| p[k] >= lo[k] && p[k] < hi[k]);
                        let noise = r.random_range(0.0..0.3f32);
                        let v = if inside { fill } else { noise };
                        occupied += (v > 0.5) as usize;
                        values.push(v);
                    }
                }
            }
            q.push(occupied as f64 / res.pow(3) as f64);
        }
        (Tensor::from_vec(values, (n, 1, res, res, res), &Device::Cpu).unwrap(), q)
    }

    fn correlation(a: &[f64], b: &[f64]) -> f64 {
        crate::pg::correlation(a, b).unwrap_or(0.0)
    }

    #[test]
    fn learns_the_occupied_fraction_online_far_better_than_chance() {
        let config = SurrogateConfig { widths: vec![4, 8], lr: 1e-2, steps: 2 };
        let mut s = Surrogate::new(&config, 16, 1, &Device::Cpu).unwrap();
        let (held_x, held_q) = boxes(48, 16, 99);
        // Untrained, the read-out is zero: every prediction is the same number.
        assert_eq!(crate::pg::correlation(&s.predict(&held_x).unwrap(), &held_q), None);
        for batch in 0..60 {
            let (x, q) = boxes(16, 16, batch);
            s.train(&x, &q).unwrap();
        }
        let pred = s.predict(&held_x).unwrap();
        let r = correlation(&pred, &held_q);
        let mse: f64 = pred.iter().zip(&held_q).map(|(p, q)| (p - q).powi(2)).sum::<f64>() / 48.0;
        let (m, sd) = crate::trainer::mean_std(&held_q);
        let baseline: f64 = held_q.iter().map(|q| (q - m).powi(2)).sum::<f64>() / 48.0;
        assert!(r > 0.9, "held-out correlation {r}");
        assert!(mse < 0.25 * baseline, "mse {mse} vs predicting the mean {baseline} (std {sd})");
        assert_eq!(s.batches(), 60);
    }

    #[test]
    fn is_deterministic_and_refuses_sizes_it_cannot_halve() {
        let config = SurrogateConfig::default();
        let (x, q) = boxes(4, 8, 3);
        let run = || {
            let mut s = Surrogate::new(&config, 8, 5, &Device::Cpu).unwrap();
            s.train(&x, &q).unwrap();
            s.predict(&x).unwrap()
        };
        assert_eq!(run(), run());
        let deep = SurrogateConfig { widths: vec![2, 2, 2, 2], ..config };
        assert!(Surrogate::new(&deep, 8, 5, &Device::Cpu).is_err());
    }

    /// The gradient of the surrogate's loss in every parameter against central finite
    /// differences, on an f64 copy of the net (4³ grids, widths [2, 3]).
    #[test]
    fn loss_gradient_matches_finite_differences() {
        let config = SurrogateConfig { widths: vec![2, 3], ..SurrogateConfig::default() };
        let s = Surrogate::new(&config, 4, 7, &Device::Cpu).unwrap();
        let mut r = train::rng::stream(7, "fd", 0);
        // Non-zero read-out so that every layer's gradient is non-zero.
        let mut params: Vec<Tensor> =
            s.params().iter().map(|p| p.to_dtype(DType::F64).unwrap()).collect();
        let k = params.len();
        params[k - 2] = Tensor::new(&[[0.7f64, -0.4, 0.9]], &Device::Cpu).unwrap();
        for p in params.iter_mut().take(k - 2) {
            let n = p.elem_count();
            let noise: Vec<f64> = (0..n).map(|_| r.random_range(-0.3..0.3)).collect();
            *p = (&*p + Tensor::from_vec(noise, p.dims(), &Device::Cpu).unwrap()).unwrap();
        }
        let xv: Vec<f64> = (0..3 * 64).map(|_| r.random_range(0.0..1.0)).collect();
        let x = Tensor::from_vec(xv, (3, 1, 4, 4, 4), &Device::Cpu).unwrap();
        let t = Tensor::new(&[0.5f64, -1.0, 2.0], &Device::Cpu).unwrap();
        let loss = |ps: &[Tensor]| mse(&forward_with(ps, &x).unwrap(), &t).unwrap();
        let vars: Vec<Var> = params.iter().map(|p| Var::from_tensor(p).unwrap()).collect();
        let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let grads = loss(&ts).backward().unwrap();
        for (i, var) in vars.iter().enumerate() {
            let g: Vec<f64> =
                grads.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            let base: Vec<f64> = params[i].flatten_all().unwrap().to_vec1().unwrap();
            for j in 0..base.len() {
                let at = |d: f64| {
                    let mut v = base.clone();
                    v[j] += d;
                    let mut ps = params.clone();
                    ps[i] = Tensor::from_vec(v, params[i].dims(), &Device::Cpu).unwrap();
                    loss(&ps).to_scalar::<f64>().unwrap()
                };
                let eps = 1e-5;
                let fd = (at(eps) - at(-eps)) / (2.0 * eps);
                assert!(
                    (fd - g[j]).abs() <= 1e-6 * (1.0 + fd.abs()),
                    "parameter {i}[{j}]: fd {fd} vs autograd {}",
                    g[j]
                );
            }
        }
    }
}
