//! The policy-gradient finetune (`pg_finetune`, the paper's Algorithm 1) and its controls and
//! variants, as one iteration on the [`Trainer`]: the weight rules, the discriminator's loss
//! forms, the update gate, which objects are scored, the learned surrogate, and the per-iteration
//! diagnostics. What each choice computes and where each variant of the game settles is derived
//! in `pg.md` beside this file.

use std::time::Instant;

use candle_core::Tensor;
use rayon::prelude::*;
use train::loss::{bce_with_logits, weighted_bce_with_logits};
use train::rng;

use crate::data::Dataset;
use crate::model::Mode;
use crate::surrogate::{Surrogate, SurrogateConfig};
use crate::trainer::{mean_std, scalar, LogRow, Objective, TrainConfig, Trainer};
use crate::Result;

/// How the generator's per-object weights are made from the batch's qualities (`pg.md` §4).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Weights {
    /// clip(1 ∓ z, 0, 2) with z the batch-standardized quality (the paper's).
    Paper,
    /// All 1: the control, the same loop with the weights taken out.
    Constant,
    /// The paper's weights permuted within the batch.
    Shuffled,
    /// 1 ∓ (2r/(m−1) − 1) from the rank r of the quality.
    Rank,
    /// exp(∓β z), normalized to mean 1.
    Exponential { beta: f64 },
    /// clip(1 ∓ (q − b)/s, 0, 2) against running means b, s² of the batch mean and variance
    /// (decay `decay` per iteration).
    Advantage { decay: f64 },
    /// Not a weight rule: the unweighted generator loss −(1/m) Σ log D(G(z)), computed without
    /// the weighting code (the oracle that `Constant` must equal bit for bit).
    Bypass,
}

/// When the discriminator updates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DUpdate {
    /// Every iteration (Algorithm 1).
    Always,
    /// While its accuracy on the batch is below the configuration's `d_accuracy_gate`.
    Gated,
}

/// The discriminator's loss (`pg.md` §3).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DLoss {
    /// BCE(D(x_d), α) + BCE(D(x_g), 0), as in plain training.
    Plain,
    /// The fake term weighted by the generator's weights.
    Weighted,
    /// The real term weighted by the weight rule applied to the real objects' qualities
    /// (statistics over the union of real and generated objects), normalized to mean 1.
    Importance,
}

/// Which generator outputs the quality scores (`pg.md` §6).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QualityMode {
    /// The train-mode objects the generator step differentiates.
    Train,
    /// G(z) in evaluation mode (running statistics), as `sample` makes them.
    Eval,
}

/// How the surrogate's prediction enters the weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SurrogateUse {
    /// Instead of the black-box quality.
    Replace,
    /// (1 − λ) q + λ · prediction.
    Blend { lambda: f64 },
}

/// The surrogate's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct SurrogateOptions {
    pub config: SurrogateConfig,
    pub use_: SurrogateUse,
    /// Iterations of this finetune during which the weights still use q.
    pub warmup: u64,
}

/// Everything that selects a variant of the finetune.
#[derive(Clone, Debug, PartialEq)]
pub struct PgOptions {
    pub objective: Objective,
    pub weights: Weights,
    pub d_update: DUpdate,
    pub discriminator: DLoss,
    pub quality_mode: QualityMode,
    pub surrogate: Option<SurrogateOptions>,
}

impl Default for PgOptions {
    /// Algorithm 1: paper weights, D every iteration, plain D loss, train-mode quality.
    fn default() -> Self {
        Self {
            objective: Objective::Minimize,
            weights: Weights::Paper,
            d_update: DUpdate::Always,
            discriminator: DLoss::Plain,
            quality_mode: QualityMode::Train,
            surrogate: None,
        }
    }
}

/// Running mean and variance of the batch quality (the `advantage` baseline).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Baseline {
    pub mean: f64,
    pub var: f64,
}

/// What a finetune carries from one iteration to the next besides the networks: the running
/// baseline and the surrogate (whose count of batches trained on times its warm-up).
#[derive(Default)]
pub struct PgState {
    pub baseline: Option<Baseline>,
    pub surrogate: Option<Surrogate>,
}

/// One generated or real object handed to the quality function.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Scored {
    /// The iteration (0-based, counted from the start of training).
    pub iteration: u64,
    /// The object's index in its batch.
    pub index: usize,
    /// A real object of the batch (`discriminator: importance`) rather than a generated one.
    pub real: bool,
}

/// The sign of the weight rules: −1 to minimize, +1 to maximize.
fn sign(objective: Objective) -> f64 {
    match objective {
        Objective::Minimize => -1.0,
        Objective::Maximize => 1.0,
    }
}

/// The paper's weights: clip(1 ∓ z, 0, 2); all 1 when the std is 0 or not finite.
pub fn paper_weights(q: &[f64], objective: Objective) -> Vec<f64> {
    let (mean, std) = mean_std(q);
    standardized(q, mean, std, objective)
}

fn standardized(q: &[f64], mean: f64, std: f64, objective: Objective) -> Vec<f64> {
    if std == 0.0 || !std.is_finite() {
        return vec![1.0; q.len()];
    }
    let s = sign(objective);
    q.iter().map(|&v| (1.0 + s * (v - mean) / std).clamp(0.0, 2.0)).collect()
}

/// Rank weights 1 ∓ (2r/(m−1) − 1), r the 0-based rank of q (ties share their mean rank); all 1
/// for a single object.
pub fn rank_weights(q: &[f64], objective: Objective) -> Vec<f64> {
    let m = q.len();
    if m < 2 {
        return vec![1.0; m];
    }
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| q[a].total_cmp(&q[b]));
    let mut rank = vec![0.0; m];
    let mut i = 0;
    while i < m {
        let mut j = i;
        while j + 1 < m && q[order[j + 1]] == q[order[i]] {
            j += 1;
        }
        let mean_rank = (i + j) as f64 / 2.0;
        for &k in &order[i..=j] {
            rank[k] = mean_rank;
        }
        i = j + 1;
    }
    let s = sign(objective);
    rank.iter().map(|&r| 1.0 + s * (2.0 * r / (m - 1) as f64 - 1.0)).collect()
}

/// exp(∓β z) normalized to mean 1; all 1 when the std is 0 or not finite.
pub fn exponential_weights(q: &[f64], objective: Objective, beta: f64) -> Vec<f64> {
    let (mean, std) = mean_std(q);
    if std == 0.0 || !std.is_finite() {
        return vec![1.0; q.len()];
    }
    let s = sign(objective);
    // Shift by the largest exponent so that no term overflows; the normalization cancels it.
    let e: Vec<f64> = q.iter().map(|&v| s * beta * (v - mean) / std).collect();
    let top = e.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = e.iter().map(|&x| (x - top).exp()).collect();
    let norm = e.iter().sum::<f64>() / e.len() as f64;
    e.iter().map(|&x| x / norm).collect()
}

/// The weights of `rule` for qualities `q` (the batch's, or the union's for the importance
/// real term); `baseline` for `Advantage` (the batch itself when there is none yet);
/// `permutation` for `Shuffled`.
fn rule_weights(
    rule: Weights,
    q: &[f64],
    objective: Objective,
    baseline: Option<Baseline>,
    permutation: impl FnOnce(usize) -> Vec<usize>,
) -> Vec<f64> {
    match rule {
        Weights::Paper => paper_weights(q, objective),
        Weights::Constant | Weights::Bypass => vec![1.0; q.len()],
        Weights::Shuffled => {
            let w = paper_weights(q, objective);
            permutation(w.len()).into_iter().map(|i| w[i]).collect()
        }
        Weights::Rank => rank_weights(q, objective),
        Weights::Exponential { beta } => exponential_weights(q, objective, beta),
        Weights::Advantage { .. } => {
            let b = baseline.unwrap_or_else(|| batch_baseline(q));
            standardized(q, b.mean, b.var.sqrt(), objective)
        }
    }
}

fn batch_baseline(q: &[f64]) -> Baseline {
    let (mean, std) = mean_std(q);
    Baseline { mean, var: std * std }
}

/// (Σw)² / Σw²: the batch size that equally weighted objects would need for the same
/// variance; 0 when every weight is 0.
pub fn effective_batch(w: &[f64]) -> f64 {
    let s: f64 = w.iter().sum();
    let s2: f64 = w.iter().map(|v| v * v).sum();
    if s2 == 0.0 {
        0.0
    } else {
        s * s / s2
    }
}

/// Pearson's correlation; `None` when either side has no spread.
pub fn correlation(a: &[f64], b: &[f64]) -> Option<f64> {
    let (ma, sa) = mean_std(a);
    let (mb, sb) = mean_std(b);
    if sa == 0.0 || sb == 0.0 || !(sa.is_finite() && sb.is_finite()) {
        return None;
    }
    let n = a.len() as f64;
    let cov = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum::<f64>() / n;
    Some(cov / (sa * sb))
}

impl Trainer {
    /// One finetune iteration (`pg.md` §1) with the variant `opts`, carrying `state` across
    /// iterations. `quality(object, densities)` scores one object of `res³` densities; it is
    /// called in parallel over the batch.
    pub fn pg_step<Q>(
        &mut self,
        data: &Dataset,
        config: &TrainConfig,
        opts: &PgOptions,
        state: &mut PgState,
        quality: &Q,
    ) -> Result<LogRow>
    where
        Q: Fn(Scored, &[f32]) -> f64 + Sync,
    {
        let m = config.batch_size;
        let z = self.noise("noise", self.iteration, m)?;
        let real = self.real_batch(data, m)?;
        self.pg_step_on(&z, &real, config, opts, state, quality)
    }

    /// [`Trainer::pg_step`] on a given noise batch `z` (m, z_dim) and real batch `real`
    /// (m, 1, r, r, r) instead of the iteration's draws (for fixtures made by other frameworks).
    pub fn pg_step_on<Q>(
        &mut self,
        z: &Tensor,
        real: &Tensor,
        config: &TrainConfig,
        opts: &PgOptions,
        state: &mut PgState,
        quality: &Q,
    ) -> Result<LogRow>
    where
        Q: Fn(Scored, &[f32]) -> f64 + Sync,
    {
        let start = Instant::now();
        let m = config.batch_size;
        let it = self.iteration;
        let per = self.arch.resolution.pow(3);
        let (z, real) = (z.clone(), real.clone());
        // Eval mode before the train-mode forward, which moves the running statistics.
        let eval = match opts.quality_mode {
            QualityMode::Eval => Some(self.generator.forward(&z, Mode::Eval)?.detach()),
            QualityMode::Train => None,
        };
        let fake = self.generator.forward(&z, Mode::Train)?;
        let scored_t = eval.unwrap_or_else(|| fake.detach());
        let scored = scored_t.flatten_all()?.to_vec1::<f32>()?;
        let score = |x: &[f32], real: bool| -> Vec<f64> {
            x.par_chunks(per)
                .enumerate()
                .map(|(index, v)| quality(Scored { iteration: it, index, real }, v))
                .collect()
        };
        let q = score(&scored, false);
        let (q_mean, q_std) = mean_std(&q);

        // The surrogate predicts the batch before it learns from it.
        let mut surrogate_corr = None;
        let mut q_used = q.clone();
        if let (Some(s), Some(so)) = (state.surrogate.as_mut(), opts.surrogate.as_ref()) {
            if s.trained() {
                let pred = s.predict(&scored_t)?;
                surrogate_corr = correlation(&pred, &q);
                if s.batches() >= so.warmup {
                    q_used = match so.use_ {
                        SurrogateUse::Replace => pred,
                        SurrogateUse::Blend { lambda } => q
                            .iter()
                            .zip(&pred)
                            .map(|(a, b)| (1.0 - lambda) * a + lambda * b)
                            .collect(),
                    };
                }
            }
        }

        let seed = self.seed;
        let shuffle = |n: usize| rng::batch_indices(&mut rng::stream(seed, "shuffle", it), n, n);
        let w = rule_weights(opts.weights, &q_used, opts.objective, state.baseline, shuffle);
        let w_t =
            Tensor::from_vec(w.iter().map(|&v| v as f32).collect::<Vec<_>>(), m, &self.device)?;

        // The importance real term: the same rule on the union's qualities.
        let real_w = match opts.discriminator {
            DLoss::Importance => {
                let host = real.flatten_all()?.to_vec1::<f32>()?;
                let q_real = score(&host, true);
                let union: Vec<f64> = q_used.iter().chain(&q_real).copied().collect();
                let shuffle_union = |n: usize| {
                    rng::batch_indices(&mut rng::stream(seed, "shuffle-union", it), n, n)
                };
                let u = rule_weights(
                    opts.weights,
                    &union,
                    opts.objective,
                    state.baseline,
                    shuffle_union,
                );
                let u = &u[m..];
                let mean = u.iter().sum::<f64>() / m as f64;
                let u: Vec<f32> =
                    u.iter().map(|&v| if mean > 0.0 { (v / mean) as f32 } else { 1.0 }).collect();
                Some(Tensor::from_vec(u, m, &self.device)?)
            }
            _ => None,
        };

        let lg = self.discriminator.forward(&fake, Mode::Train, true)?;
        let d_g: Vec<f64> =
            candle_nn::ops::sigmoid(&lg)?.to_vec1::<f32>()?.iter().map(|&v| v as f64).collect();
        let loss = match opts.weights {
            Weights::Bypass => bce_with_logits(&lg, 1.0)?,
            _ => weighted_bce_with_logits(&lg, 1.0, &w_t)?,
        };
        let loss_g = self.check(scalar(&loss)?, "generator loss")?;
        let grads = loss.backward()?;
        self.adam_g.step(&grads)?;

        let fake_w = (opts.discriminator == DLoss::Weighted).then_some(&w_t);
        let gated = opts.d_update == DUpdate::Gated;
        let (loss_d, d_real, d_fake, d_updated) =
            self.d_step(&real, &fake.detach(), config, gated, real_w.as_ref(), fake_w)?;

        if let Some(s) = state.surrogate.as_mut() {
            s.train(&scored_t, &q)?;
        }
        if let Weights::Advantage { decay } = opts.weights {
            let b = batch_baseline(&q_used);
            state.baseline = Some(match state.baseline {
                None => b,
                Some(old) => Baseline {
                    mean: decay * old.mean + (1.0 - decay) * b.mean,
                    var: decay * old.var + (1.0 - decay) * b.var,
                },
            });
        }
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
            quality_d_corr: correlation(&d_g, &q),
            effective_batch: Some(effective_batch(&w)),
            weight_mean: Some(w.iter().sum::<f64>() / m as f64),
            surrogate_corr,
            seconds: start.elapsed().as_secs_f64(),
        })
    }
}

/// The `format` metadata of a saved [`PgState`].
pub const STATE_FORMAT: &str = "pipeline-pg-state/1";

impl PgState {
    /// The state a finetune with `opts` starts from: no baseline yet, a fresh surrogate (drawn
    /// from `seed`) when `opts` asks for one.
    pub fn new(
        opts: &PgOptions,
        resolution: usize,
        seed: u64,
        device: &candle_core::Device,
    ) -> Result<Self> {
        let surrogate = match &opts.surrogate {
            Some(so) => Some(Surrogate::new(&so.config, resolution, seed, device)?),
            None => None,
        };
        Ok(Self { baseline: None, surrogate })
    }

    /// The state as safetensors bytes (the surrogate's tensors, the baseline in the metadata,
    /// f64 values by their bits).
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let mut tensors = train::checkpoint::Tensors::new();
        let mut meta = train::checkpoint::Metadata::new();
        meta.insert("format".into(), STATE_FORMAT.into());
        if let Some(b) = self.baseline {
            meta.insert(
                "baseline".into(),
                format!("{:016x} {:016x}", b.mean.to_bits(), b.var.to_bits()),
            );
        }
        if let Some(s) = &self.surrogate {
            s.save(&mut tensors, &mut meta)?;
        }
        Ok(train::checkpoint::to_bytes(&tensors, &meta)?)
    }

    /// The state in `bytes` of [`PgState::to_bytes`], for a finetune with `opts` (the surrogate
    /// must be the one `opts` describes).
    pub fn from_bytes(
        bytes: &[u8],
        opts: &PgOptions,
        resolution: usize,
        seed: u64,
        device: &candle_core::Device,
    ) -> Result<Self> {
        let (tensors, meta) = train::checkpoint::from_bytes(bytes)?;
        let format = train::checkpoint::meta(&meta, "format")?;
        if format != STATE_FORMAT {
            return Err(crate::GanError::Checkpoint(format!(
                "format `{format}` is not `{STATE_FORMAT}`"
            )));
        }
        let mut state = Self::new(opts, resolution, seed, device)?;
        state.baseline = match meta.get("baseline") {
            None => None,
            Some(text) => {
                let [mean, var] = parse_bits::<2>(text, "baseline")?;
                Some(Baseline { mean, var })
            }
        };
        if let Some(s) = state.surrogate.as_mut() {
            s.load(&tensors, &meta)?;
        }
        Ok(state)
    }
}

/// `N` f64 values written as the hex of their bits, separated by spaces.
pub(crate) fn parse_bits<const N: usize>(text: &str, what: &str) -> Result<[f64; N]> {
    let bad = |m: String| crate::GanError::Checkpoint(format!("{what}: {m}"));
    let values: Vec<f64> = text
        .split(' ')
        .map(|h| u64::from_str_radix(h, 16).map(f64::from_bits))
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| bad(e.to_string()))?;
    values.try_into().map_err(|v: Vec<f64>| bad(format!("{} numbers, not {N}", v.len())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Architecture, Checkpoint};

    const Q: [f64; 6] = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0];

    fn mean(w: &[f64]) -> f64 {
        w.iter().sum::<f64>() / w.len() as f64
    }

    #[test]
    fn rank_weights_are_linear_in_the_rank_with_ties_shared() {
        let w = rank_weights(&Q, Objective::Minimize);
        // Ranks: 1.0 (twice, ranks 0 and 1) → 0.5; 3 → 2; 4 → 3; 5 → 4; 9 → 5; m − 1 = 5.
        let want: Vec<f64> =
            [2.0, 0.5, 3.0, 0.5, 4.0, 5.0].iter().map(|r| 1.0 - (2.0 * r / 5.0 - 1.0)).collect();
        assert_eq!(w, want);
        assert!((mean(&w) - 1.0).abs() < 1e-15);
        assert!(w.iter().all(|v| (0.0..=2.0).contains(v)));
        let up = rank_weights(&Q, Objective::Maximize);
        assert!(w.iter().zip(&up).all(|(a, b)| (a + b - 2.0).abs() < 1e-15));
        // Invariant to a monotone transform of q, and an outlier is just the worst.
        let cubed: Vec<f64> =
            Q.iter().map(|q| q * q * q + 1e6 * (*q == 9.0) as u8 as f64).collect();
        assert_eq!(rank_weights(&cubed, Objective::Minimize), w);
        assert_eq!(rank_weights(&[2.0], Objective::Minimize), [1.0]);
        assert_eq!(rank_weights(&[2.0, 2.0, 2.0], Objective::Minimize), [1.0, 1.0, 1.0]);
    }

    #[test]
    fn exponential_weights_have_mean_one_and_follow_the_objective() {
        let (m, s) = mean_std(&Q);
        for beta in [0.1, 1.0, 3.0] {
            let w = exponential_weights(&Q, Objective::Minimize, beta);
            assert!((mean(&w) - 1.0).abs() < 1e-12, "{beta}");
            let raw: Vec<f64> = Q.iter().map(|q| (-beta * (q - m) / s).exp()).collect();
            let norm = mean(&raw);
            for (a, b) in w.iter().zip(&raw) {
                assert!((a - b / norm).abs() < 1e-12);
            }
            // The best (lowest) quality gets the largest weight.
            assert_eq!(w[1], w.iter().cloned().fold(0.0, f64::max));
        }
        // Small β approaches constant weights; large β concentrates (a smaller effective batch).
        let ess = |beta| effective_batch(&exponential_weights(&Q, Objective::Maximize, beta));
        assert!(ess(1e-6) > 6.0 - 1e-6 && ess(0.5) > ess(3.0));
        // Huge exponents do not overflow.
        let w = exponential_weights(&[0.0, 1e300, -1e300], Objective::Minimize, 1e3);
        assert!(w.iter().all(|v| v.is_finite()), "{w:?}");
        assert_eq!(exponential_weights(&[4.0, 4.0], Objective::Minimize, 1.0), [1.0, 1.0]);
    }

    #[test]
    fn advantage_weights_standardize_against_the_baseline() {
        let b = Baseline { mean: 2.0, var: 4.0 };
        let w = rule_weights(
            Weights::Advantage { decay: 0.9 },
            &Q,
            Objective::Minimize,
            Some(b),
            |_| unreachable!(),
        );
        let want: Vec<f64> = Q.iter().map(|q| (1.0 - (q - 2.0) / 2.0).clamp(0.0, 2.0)).collect();
        assert_eq!(w, want);
        // A whole batch better than the baseline gets weights above 1 on average.
        let better = rule_weights(
            Weights::Advantage { decay: 0.9 },
            &[0.5, 1.0, 1.5],
            Objective::Minimize,
            Some(b),
            |_| unreachable!(),
        );
        assert!(mean(&better) > 1.0, "{better:?}");
        // Without a baseline (the first iteration) it is the paper's rule.
        let first = rule_weights(
            Weights::Advantage { decay: 0.9 },
            &Q,
            Objective::Minimize,
            None,
            |_| unreachable!(),
        );
        assert_eq!(first, paper_weights(&Q, Objective::Minimize));
    }

    #[test]
    fn shuffled_weights_permute_the_papers() {
        let perm = |n: usize| rng::batch_indices(&mut rng::stream(1, "shuffle", 0), n, n);
        let s = rule_weights(Weights::Shuffled, &Q, Objective::Minimize, None, perm);
        let mut a = s.clone();
        let mut b = paper_weights(&Q, Objective::Minimize);
        assert_ne!(s, b, "a permutation of six distinct-ish weights moves some");
        a.sort_by(f64::total_cmp);
        b.sort_by(f64::total_cmp);
        assert_eq!(a, b);
        assert_eq!(rule_weights(Weights::Constant, &Q, Objective::Minimize, None, perm), [1.0; 6]);
    }

    #[test]
    fn effective_batch_and_correlation() {
        assert_eq!(effective_batch(&[1.0; 8]), 8.0);
        assert_eq!(effective_batch(&[2.0, 0.0, 0.0, 0.0]), 1.0);
        assert_eq!(effective_batch(&[0.0, 0.0]), 0.0);
        assert!((effective_batch(&[2.0, 1.0, 1.0]) - 16.0 / 6.0).abs() < 1e-15);
        let r = correlation(&[1.0, 2.0, 3.0, 4.0], &[2.0, 4.1, 5.9, 8.0]).unwrap();
        assert!(r > 0.99 && r <= 1.0, "{r}");
        assert!((correlation(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]).unwrap() + 1.0).abs() < 1e-12);
        assert_eq!(correlation(&[1.0, 1.0], &[1.0, 2.0]), None);
    }

    fn tiny() -> (Checkpoint, Dataset) {
        let arch = Architecture {
            resolution: 8,
            z_dim: 4,
            g_widths: vec![4],
            d_widths: vec![4],
            mbd_kernels: 2,
            mbd_kernel_dim: 2,
            d_first_batch_norm: true,
        };
        let config = TrainConfig { batch_size: 4, lr_d: 1e-3, ..TrainConfig::default() };
        let values: Vec<f32> =
            (0..6 * 512).map(|i| ((i * 7 + i / 512) % 5 == 0) as u8 as f32).collect();
        let data = Dataset::from_densities(8, values).unwrap();
        let mut t = Trainer::new(arch, 2, &config, candle_core::Device::Cpu).unwrap();
        for _ in 0..3 {
            t.train_step(&data, &config).unwrap();
        }
        (t.checkpoint().unwrap(), data)
    }

    /// The eval-mode quality is that of G(z) with the running statistics at the iteration's
    /// start, the train-mode one that of the batch-statistics forward the gradient goes through.
    #[test]
    fn quality_mode_scores_the_objects_it_names() {
        let (ck, data) = tiny();
        let config = TrainConfig { batch_size: 4, ..TrainConfig::default() };
        let mean_density =
            |_: Scored, v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
        let logged = |mode| {
            let mut t =
                Trainer::from_checkpoint(&ck, 9, &config, candle_core::Device::Cpu).unwrap();
            let opts = PgOptions { quality_mode: mode, ..PgOptions::default() };
            t.pg_step(&data, &config, &opts, &mut PgState::default(), &mean_density)
                .unwrap()
                .quality_mean
                .unwrap()
        };
        let direct = |mode| {
            let mut t =
                Trainer::from_checkpoint(&ck, 9, &config, candle_core::Device::Cpu).unwrap();
            let z = t.noise("noise", t.iteration, 4).unwrap();
            let x = t
                .generator
                .forward(&z, mode)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let q: Vec<f64> = x
                .chunks(512)
                .map(|v| mean_density(Scored { iteration: 0, index: 0, real: false }, v))
                .collect();
            mean(&q)
        };
        let (train, eval) = (logged(QualityMode::Train), logged(QualityMode::Eval));
        assert_eq!(train, direct(Mode::Train));
        assert_eq!(eval, direct(Mode::Eval));
        assert_ne!(train, eval, "the two modes make different objects from the same z");
    }

    #[test]
    fn carried_state_round_trips_exactly() {
        let so = SurrogateOptions {
            config: SurrogateConfig::default(),
            use_: SurrogateUse::Replace,
            warmup: 0,
        };
        let opts = PgOptions { surrogate: Some(so), ..PgOptions::default() };
        let dev = candle_core::Device::Cpu;
        let mut state = PgState::new(&opts, 8, 3, &dev).unwrap();
        state.baseline = Some(Baseline { mean: 0.1 + 0.2, var: f64::MIN_POSITIVE });
        let x = Tensor::from_vec(
            (0..2 * 512).map(|i| (i % 3) as f32 / 2.0).collect::<Vec<_>>(),
            (2, 1, 8, 8, 8),
            &dev,
        )
        .unwrap();
        state.surrogate.as_mut().unwrap().train(&x, &[0.25, 0.75]).unwrap();
        let bytes = state.to_bytes().unwrap();
        let back = PgState::from_bytes(&bytes, &opts, 8, 3, &dev).unwrap();
        assert_eq!(back.baseline, state.baseline);
        assert_eq!(back.to_bytes().unwrap(), bytes);
        let s = back.surrogate.as_ref().unwrap();
        assert_eq!(s.batches(), 1);
        assert_eq!(s.predict(&x).unwrap(), state.surrogate.as_ref().unwrap().predict(&x).unwrap());
        // Another surrogate size is refused.
        let mut other = opts.clone();
        other.surrogate.as_mut().unwrap().config.widths = vec![4];
        assert!(PgState::from_bytes(&bytes, &other, 8, 3, &dev).is_err());
    }
}
