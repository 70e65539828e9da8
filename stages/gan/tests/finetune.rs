//! The finetune's one loop (`gan::pg`, derived in `src/pg.md`): the control is the paper's loop
//! with the weights taken out, bit for bit; the quality, the weights and the carried state are
//! the only things a variant changes; a finetune resumes exactly with its baseline and
//! surrogate.

use gan::{
    Architecture, Checkpoint, DLoss, DUpdate, Dataset, Objective, PgOptions, PgState, QualityMode,
    Scored, SurrogateConfig, SurrogateOptions, SurrogateUse, TrainConfig, Trainer, Weights,
};

const RES: usize = 8;

fn arch() -> Architecture {
    Architecture {
        resolution: RES,
        z_dim: 6,
        g_widths: vec![6],
        d_widths: vec![6],
        mbd_kernels: 3,
        mbd_kernel_dim: 2,
        d_first_batch_norm: true,
    }
}

fn config() -> TrainConfig {
    TrainConfig { batch_size: 6, lr_g: 2e-3, lr_d: 1e-3, ..TrainConfig::default() }
}

/// Boxes of varying size, and a checkpoint after a few plain iterations on them.
fn warm() -> (Checkpoint, Dataset) {
    let n = RES * RES * RES;
    let mut values = vec![0.0f32; 12 * n];
    for (k, obj) in values.chunks_mut(n).enumerate() {
        let hi = 3 + k % 5;
        for z in 1..hi {
            for y in 2..7 {
                for x in 1..=hi {
                    obj[x + RES * (y + RES * z)] = 1.0;
                }
            }
        }
    }
    let data = Dataset::from_densities(RES, values).unwrap();
    let mut t = Trainer::new(arch(), 4, &config(), gan::Device::Cpu).unwrap();
    for _ in 0..4 {
        t.train_step(&data, &config()).unwrap();
    }
    (t.checkpoint().unwrap(), data)
}

fn occupancy(_: Scored, v: &[f32]) -> f64 {
    v.iter().filter(|&&d| d > 0.5).count() as f64 / v.len() as f64
}

/// A noisy quality that also depends on which object it is (like a sampled grasp quality).
fn noisy(s: Scored, v: &[f32]) -> f64 {
    let mean = v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
    mean + 0.01 * ((s.iteration * 31 + s.index as u64 * 7 + s.real as u64) % 11) as f64
}

/// `iterations` finetune iterations of `opts` from `ck`: the trainer, its carried state, the log.
fn finetune(
    ck: &Checkpoint,
    data: &Dataset,
    opts: &PgOptions,
    quality: &(dyn Fn(Scored, &[f32]) -> f64 + Sync),
    iterations: usize,
) -> (Trainer, PgState, Vec<gan::LogRow>) {
    let mut t = Trainer::from_checkpoint(ck, 8, &config(), gan::Device::Cpu).unwrap();
    let mut state = PgState::new(opts, RES, 8, &gan::Device::Cpu).unwrap();
    let rows = (0..iterations)
        .map(|_| t.pg_step(data, &config(), opts, &mut state, &quality).unwrap())
        .collect();
    (t, state, rows)
}

fn bytes(t: &Trainer) -> Vec<u8> {
    t.checkpoint().unwrap().to_bytes().unwrap()
}

fn opts(weights: Weights) -> PgOptions {
    PgOptions { weights, ..PgOptions::default() }
}

#[test]
fn constant_weights_are_the_unweighted_loop_bit_for_bit() {
    let (ck, data) = warm();
    let (bypass, _, bypass_log) = finetune(&ck, &data, &opts(Weights::Bypass), &occupancy, 4);
    let (constant, _, constant_log) = finetune(&ck, &data, &opts(Weights::Constant), &occupancy, 4);
    assert_eq!(bytes(&constant), bytes(&bypass));
    let losses =
        |rows: &[gan::LogRow]| rows.iter().map(|r| (r.loss_g, r.loss_d)).collect::<Vec<_>>();
    assert_eq!(losses(&constant_log), losses(&bypass_log));
    // The weighted and importance discriminator losses with unit weights are the plain one.
    for d in [DLoss::Weighted, DLoss::Importance] {
        let o = PgOptions { discriminator: d, ..opts(Weights::Constant) };
        let (t, _, _) = finetune(&ck, &data, &o, &noisy, 4);
        assert_eq!(bytes(&t), bytes(&constant), "{d:?} with constant weights");
    }
    // A constant-weight finetune's log still has the quality, and the full batch as its size.
    assert!(constant_log
        .iter()
        .all(|r| r.quality_mean.is_some() && r.effective_batch == Some(6.0)));
}

#[test]
fn only_the_weights_differ_between_branches() {
    let (ck, data) = warm();
    // With constant weights the quality function changes the log, not the training.
    let (a, _, a_log) = finetune(&ck, &data, &opts(Weights::Constant), &occupancy, 3);
    let (b, _, b_log) = finetune(&ck, &data, &opts(Weights::Constant), &noisy, 3);
    assert_eq!(bytes(&a), bytes(&b));
    assert_ne!(a_log[0].quality_mean, b_log[0].quality_mean);
    // The branches see the same first batch: the same qualities, different weights.
    for w in [
        Weights::Paper,
        Weights::Shuffled,
        Weights::Rank,
        Weights::Exponential { beta: 1.0 },
        Weights::Advantage { decay: 0.9 },
    ] {
        let (t, _, log) = finetune(&ck, &data, &opts(w), &noisy, 3);
        let (c, _, c_log) = finetune(&ck, &data, &opts(Weights::Constant), &noisy, 3);
        assert_eq!(log[0].quality_mean, c_log[0].quality_mean, "{w:?}");
        assert_eq!(log[0].quality_std, c_log[0].quality_std, "{w:?}");
        assert_eq!(log[0].d_real, c_log[0].d_real, "{w:?}: the same D at the start");
        assert_ne!(bytes(&t), bytes(&c), "{w:?} changes the training");
        assert!(log[0].effective_batch.unwrap() < 6.0, "{w:?}: {:?}", log[0].effective_batch);
    }
    let (p, _, _) = finetune(&ck, &data, &opts(Weights::Paper), &noisy, 3);
    let (s, _, _) = finetune(&ck, &data, &opts(Weights::Shuffled), &noisy, 3);
    assert_ne!(bytes(&p), bytes(&s));
}

#[test]
fn the_discriminator_updates_always_or_while_the_gate_lets_it() {
    let (ck, data) = warm();
    let (t, _, log) = finetune(&ck, &data, &opts(Weights::Paper), &occupancy, 3);
    assert!(log.iter().all(|r| r.d_updated));
    assert_eq!(t.adam_d.step, ck.discriminator_steps + 3);
    let closed = PgOptions { d_update: DUpdate::Gated, ..opts(Weights::Paper) };
    let mut t = Trainer::from_checkpoint(
        &ck,
        8,
        &TrainConfig { d_accuracy_gate: 0.0, ..config() },
        gan::Device::Cpu,
    )
    .unwrap();
    let mut state = PgState::default();
    for _ in 0..3 {
        let c = TrainConfig { d_accuracy_gate: 0.0, ..config() };
        assert!(!t.pg_step(&data, &c, &closed, &mut state, &occupancy).unwrap().d_updated);
    }
    assert_eq!(t.adam_d.step, ck.discriminator_steps);
}

#[test]
fn importance_scores_the_real_batch_too() {
    let (ck, data) = warm();
    let calls = std::sync::Mutex::new(Vec::new());
    let q = |s: Scored, v: &[f32]| {
        calls.lock().unwrap().push(s);
        noisy(s, v)
    };
    let o = PgOptions { discriminator: DLoss::Importance, ..opts(Weights::Paper) };
    let (imp, _, _) = finetune(&ck, &data, &o, &q, 2);
    let calls = calls.into_inner().unwrap();
    assert_eq!(calls.iter().filter(|s| s.real).count(), 12);
    assert_eq!(calls.iter().filter(|s| !s.real).count(), 12);
    let (plain, _, _) = finetune(&ck, &data, &opts(Weights::Paper), &noisy, 2);
    let (weighted, _, _) = finetune(
        &ck,
        &data,
        &PgOptions { discriminator: DLoss::Weighted, ..opts(Weights::Paper) },
        &noisy,
        2,
    );
    assert_ne!(bytes(&imp), bytes(&plain));
    assert_ne!(bytes(&weighted), bytes(&plain));
    assert_ne!(bytes(&weighted), bytes(&imp));
}

fn carrying() -> PgOptions {
    let so = SurrogateOptions {
        config: SurrogateConfig { widths: vec![2], lr: 1e-2, steps: 2 },
        use_: SurrogateUse::Blend { lambda: 0.5 },
        warmup: 1,
    };
    PgOptions {
        weights: Weights::Advantage { decay: 0.8 },
        quality_mode: QualityMode::Eval,
        surrogate: Some(so),
        objective: Objective::Maximize,
        ..PgOptions::default()
    }
}

#[test]
fn a_finetune_with_carried_state_resumes_exactly() {
    let (ck, data) = warm();
    let o = carrying();
    let (straight, straight_state, log) = finetune(&ck, &data, &o, &noisy, 5);
    assert!(log[2..].iter().all(|r| r.surrogate_corr.is_some()), "{log:?}");
    assert!(log.iter().any(|r| r.weight_mean != Some(1.0)));
    for k in 1..5 {
        let (first, state, _) = finetune(&ck, &data, &o, &noisy, k);
        let saved = (first.checkpoint().unwrap().to_bytes().unwrap(), state.to_bytes().unwrap());
        let mut t = Trainer::from_checkpoint(
            &Checkpoint::from_bytes(&saved.0).unwrap(),
            8,
            &config(),
            gan::Device::Cpu,
        )
        .unwrap();
        let mut s = PgState::from_bytes(&saved.1, &o, RES, 8, &gan::Device::Cpu).unwrap();
        for _ in k..5 {
            t.pg_step(&data, &config(), &o, &mut s, &noisy).unwrap();
        }
        assert_eq!(bytes(&t), bytes(&straight), "resumed after {k}");
        assert_eq!(s.to_bytes().unwrap(), straight_state.to_bytes().unwrap(), "state after {k}");
    }
    // Losing the carried state (a fresh baseline and surrogate) gives another run.
    let (first, _, _) = finetune(&ck, &data, &o, &noisy, 2);
    let mut t =
        Trainer::from_checkpoint(&first.checkpoint().unwrap(), 8, &config(), gan::Device::Cpu)
            .unwrap();
    let mut fresh = PgState::new(&o, RES, 8, &gan::Device::Cpu).unwrap();
    for _ in 2..5 {
        t.pg_step(&data, &config(), &o, &mut fresh, &noisy).unwrap();
    }
    assert_ne!(bytes(&t), bytes(&straight));
}

#[test]
fn thread_count_changes_no_variant() {
    let (ck, data) = warm();
    let o = PgOptions { discriminator: DLoss::Importance, ..carrying() };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let (t, s, _) = finetune(&ck, &data, &o, &noisy, 3);
            (bytes(&t), s.to_bytes().unwrap())
        })
    };
    assert!(run(1) == run(2), "1 and 2 threads differ");
}
