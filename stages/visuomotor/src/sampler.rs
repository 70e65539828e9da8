//! The RL sampling module (`specs/visuomotor.md`, "Models"): a small policy that decides, frame
//! by frame, whether the motor network's mixture is sampled away from its mode — the seed's
//! "low-probability events" after a disturbance, detected from a jump in the latent.
//!
//! The policy is logistic over [`FEATURES`] values of the frame: a bias, the jump
//! `‖zₜ − zₜ₋₁‖ / √len(z)` (root mean square; 0 at the first frame) and the mixture's
//! uncertainty `1 − maxₖ πₖ`. With probability `σ(w·x)` the frame's joints come from a
//! component other than the most probable one, drawn in proportion to the weights of the
//! others (its mean); otherwise from the mode. Training is REINFORCE with a moving baseline:
//! `w ← w + lr · mean over episodes of (r − b) Σₜ ∇ log p(aₜ | xₜ)`, the reward r being the
//! episode's success (see `train_rl_sampler`).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use train::checkpoint::{self, Progress, Tensors};

/// The checkpoint format of a trained sampler.
pub const FORMAT: &str = "pipeline-rl-sampler/1";

/// Values of a frame's features: bias, latent jump, mixture uncertainty.
pub const FEATURES: usize = 3;

/// The logistic policy's weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sampler {
    pub weights: [f32; FEATURES],
}

/// One frame's decision, kept for the policy gradient.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    pub features: [f32; FEATURES],
    pub sampled: bool,
}

impl Sampler {
    /// A sampler that samples with probability `p` whatever it sees.
    pub fn constant(p: f64) -> Self {
        let bias = (p / (1.0 - p)).ln() as f32;
        Self { weights: [bias, 0.0, 0.0] }
    }

    /// The features of a frame with latent `z` after `previous` (none at the first frame)
    /// whose mixture has largest weight `top`.
    pub fn features(z: &[f32], previous: Option<&[f32]>, top: f32) -> [f32; FEATURES] {
        let jump = previous.map_or(0.0, |p| {
            let sq: f64 = z.iter().zip(p).map(|(a, b)| ((a - b) as f64).powi(2)).sum();
            (sq / z.len().max(1) as f64).sqrt() as f32
        });
        [1.0, jump, 1.0 - top]
    }

    /// The probability of sampling away from the mode at features `x`.
    pub fn probability(&self, x: &[f32; FEATURES]) -> f64 {
        let s: f64 = self.weights.iter().zip(x).map(|(w, v)| *w as f64 * *v as f64).sum();
        1.0 / (1.0 + (-s).exp())
    }

    /// ∇_w log p(a | x) of decision `d`: `(a − σ(w·x)) · x`.
    pub fn grad_log_prob(&self, d: &Decision) -> [f64; FEATURES] {
        let p = self.probability(&d.features);
        let a = if d.sampled { 1.0 } else { 0.0 };
        std::array::from_fn(|k| (a - p) * d.features[k] as f64)
    }

    /// log p(a | x) of decision `d` (for the tests' finite differences).
    pub fn log_prob(&self, d: &Decision) -> f64 {
        let p = self.probability(&d.features);
        if d.sampled {
            p.ln()
        } else {
            (1.0 - p).ln()
        }
    }

    /// The REINFORCE direction of a batch: per episode its reward and decisions; the mean
    /// over episodes of `(r − baseline) Σₜ ∇ log p(aₜ | xₜ)`.
    pub fn policy_gradient(
        &self,
        episodes: &[(f64, Vec<Decision>)],
        baseline: f64,
    ) -> [f64; FEATURES] {
        let mut g = [0f64; FEATURES];
        for (reward, decisions) in episodes {
            let advantage = reward - baseline;
            for d in decisions {
                for (gk, v) in g.iter_mut().zip(self.grad_log_prob(d)) {
                    *gk += advantage * v;
                }
            }
        }
        let n = episodes.len().max(1) as f64;
        g.map(|v| v / n)
    }
}

/// A sampler in training: its weights, the reward baseline, iterations done and the seed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SamplerState {
    pub sampler: Sampler,
    pub baseline: f64,
    pub iteration: u64,
    pub seed: u64,
}

impl SamplerState {
    /// Checkpoint bytes of format [`FORMAT`]: the weights as tensor `sampler.weights`, the
    /// baseline's bits in the metadata.
    pub fn to_bytes(&self) -> train::Result<Vec<u8>> {
        let mut tensors = Tensors::new();
        tensors.insert("sampler.weights".into(), (vec![FEATURES], self.sampler.weights.to_vec()));
        let progress = Progress {
            iteration: self.iteration,
            seed: self.seed,
            generator_steps: self.iteration,
            discriminator_steps: 0,
        };
        let architecture = format!("{{\"features\":{FEATURES}}}");
        let extra = [("baseline", self.baseline.to_bits().to_string())];
        checkpoint::write_training(&tensors, FORMAT, architecture, &progress, &extra)
    }

    pub fn from_bytes(bytes: &[u8]) -> train::Result<Self> {
        let (tensors, meta, progress) =
            checkpoint::read_training(bytes, FORMAT, " (not an RL sampler's checkpoint)")?;
        let weights = match tensors.get("sampler.weights") {
            Some((shape, v)) if shape == &[FEATURES] => std::array::from_fn(|k| v[k]),
            _ => {
                return Err(train::Error::Checkpoint(format!(
                    "`sampler.weights` must hold {FEATURES} values"
                )))
            }
        };
        let baseline = f64::from_bits(checkpoint::meta_u64(&meta, "baseline")?);
        Ok(Self {
            sampler: Sampler { weights },
            baseline,
            iteration: progress.iteration,
            seed: progress.seed,
        })
    }
}

/// Which component a frame uses: the mode, or (sampled) another one drawn in proportion to
/// the weights of the others. `weights` are the mixture's, `u` the decision's and `v` the
/// component's uniform draws in [0, 1).
pub fn component(weights: &[f32], sampled: bool, v: f64) -> usize {
    let mode = weights
        .iter()
        .enumerate()
        .fold(0, |best, (k, &w)| if w > weights[best] { k } else { best });
    if !sampled || weights.len() < 2 {
        return mode;
    }
    let rest: f64 =
        weights.iter().enumerate().filter(|&(k, _)| k != mode).map(|(_, &w)| w as f64).sum();
    let mut left = v * rest;
    let mut last = mode;
    for (k, &w) in weights.iter().enumerate() {
        if k == mode {
            continue;
        }
        last = k;
        left -= w as f64;
        if left < 0.0 {
            return k;
        }
    }
    last
}

/// A sampler acting in one episode: its weights, random stream and decisions so far.
pub struct Sampling {
    pub sampler: Sampler,
    pub rng: ChaCha8Rng,
    pub decisions: Vec<Decision>,
    previous: Option<Vec<f32>>,
}

impl Sampling {
    pub fn new(sampler: Sampler, rng: ChaCha8Rng) -> Self {
        Self { sampler, rng, decisions: Vec::new(), previous: None }
    }

    /// The component of this frame's mixture (weights `weights`) for latent `z`.
    pub fn choose(&mut self, z: &[f32], weights: &[f32]) -> usize {
        let top = weights.iter().copied().fold(0f32, f32::max);
        let features = Sampler::features(z, self.previous.as_deref(), top);
        let sampled = self.rng.random::<f64>() < self.sampler.probability(&features);
        let v = self.rng.random::<f64>();
        self.decisions.push(Decision { features, sampled });
        self.previous = Some(z.to_vec());
        component(weights, sampled, v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn decision(x: [f32; FEATURES], sampled: bool) -> Decision {
        Decision { features: x, sampled }
    }

    #[test]
    fn a_checkpoint_round_trips_exactly_and_others_are_refused() {
        let s = SamplerState {
            sampler: Sampler { weights: [0.1, -2.5, 1e-7] },
            baseline: 0.123456789,
            iteration: 7,
            seed: 42,
        };
        let bytes = s.to_bytes().unwrap();
        assert_eq!(SamplerState::from_bytes(&bytes).unwrap(), s);
        let mut tensors = Tensors::new();
        tensors.insert("sampler.weights".into(), (vec![2], vec![0.0, 1.0]));
        let p = Progress { iteration: 0, seed: 0, generator_steps: 0, discriminator_steps: 0 };
        let extra = [("baseline", "0".to_string())];
        let two = checkpoint::write_training(&tensors, FORMAT, "{}".into(), &p, &extra).unwrap();
        let e = SamplerState::from_bytes(&two).unwrap_err().to_string();
        assert!(e.contains("3 values"), "{e}");
        let other =
            checkpoint::write_training(&tensors, "pipeline-motor/1", "{}".into(), &p, &extra);
        let e = SamplerState::from_bytes(&other.unwrap()).unwrap_err().to_string();
        assert!(e.contains("not an RL sampler"), "{e}");
    }

    #[test]
    fn features_measure_the_jump_and_the_uncertainty() {
        let z = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(Sampler::features(&z, None, 0.75), [1.0, 0.0, 0.25]);
        let f = Sampler::features(&z, Some(&[1.0, 2.0, 3.0, 0.0]), 1.0);
        assert_eq!(f, [1.0, 2.0, 0.0]); // √(16 / 4)
        let p = Sampler::constant(0.2).probability(&f);
        assert!((p - 0.2).abs() < 1e-6, "{p}");
    }

    #[test]
    fn the_gradient_of_the_log_probability_matches_finite_differences() {
        let s = Sampler { weights: [0.3, -1.2, 2.0] };
        for d in [decision([1.0, 0.4, 0.7], true), decision([1.0, 2.5, 0.1], false)] {
            let g = s.grad_log_prob(&d);
            for (k, gk) in g.iter().enumerate() {
                let h = 1e-3f32;
                let mut up = s;
                up.weights[k] += h;
                let mut down = s;
                down.weights[k] -= h;
                let fd = (up.log_prob(&d) - down.log_prob(&d)) / (2.0 * h as f64);
                assert!((fd - gk).abs() < 1e-4, "feature {k}: {fd} vs {gk}");
            }
        }
    }

    #[test]
    fn reinforce_learns_to_sample_where_sampling_pays() {
        // A bandit: sampling is rewarded when the jump is large and punished when it is small.
        let mut s = Sampler::constant(0.5);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut baseline = 0.0;
        for _ in 0..400 {
            let episodes: Vec<(f64, Vec<Decision>)> = (0..16)
                .map(|_| {
                    let jump = if rng.random_bool(0.5) { 2.0 } else { 0.0 };
                    let x = [1.0, jump, 0.5];
                    let sampled = rng.random::<f64>() < s.probability(&x);
                    let reward = if sampled == (jump > 1.0) { 1.0 } else { 0.0 };
                    (reward, vec![decision(x, sampled)])
                })
                .collect();
            let g = s.policy_gradient(&episodes, baseline);
            for (w, d) in s.weights.iter_mut().zip(g) {
                *w += (0.5 * d) as f32;
            }
            let mean = episodes.iter().map(|e| e.0).sum::<f64>() / 16.0;
            baseline = 0.9 * baseline + 0.1 * mean;
        }
        assert!(s.probability(&[1.0, 2.0, 0.5]) > 0.9, "{:?}", s.weights);
        assert!(s.probability(&[1.0, 0.0, 0.5]) < 0.1, "{:?}", s.weights);
    }

    #[test]
    fn a_sampled_frame_never_takes_the_mode_and_follows_the_other_weights() {
        let w = [0.1, 0.6, 0.3];
        assert_eq!(component(&w, false, 0.99), 1);
        // The others: 0 with 0.1/0.4, 2 with 0.3/0.4.
        assert_eq!(component(&w, true, 0.0), 0);
        assert_eq!(component(&w, true, 0.24), 0);
        assert_eq!(component(&w, true, 0.26), 2);
        assert_eq!(component(&w, true, 0.999), 2);
        assert_eq!(component(&[1.0], true, 0.5), 0);
        let mut counts = [0; 3];
        let mut sampling = Sampling::new(Sampler::constant(0.999), ChaCha8Rng::seed_from_u64(1));
        for _ in 0..4000 {
            counts[sampling.choose(&[0.0], &w)] += 1;
        }
        assert!(counts[1] < 40, "{counts:?}");
        let share = counts[0] as f64 / (counts[0] + counts[2]) as f64;
        assert!((share - 0.25).abs() < 0.03, "{counts:?}");
        assert_eq!(sampling.decisions.len(), 4000);
    }
}
