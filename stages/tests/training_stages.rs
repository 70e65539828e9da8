//! The training stage kinds as the engine calls them (`validate`, then `run` on a context):
//! `train_gan` (fresh, resumed from a checkpoint, and resumed after an interruption from a saved
//! state), `pg_finetune` and `sample`, on a tiny 16³ prior.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use arrow::array::{Array, AsArray, RecordBatch};
use arrow::datatypes::{Float64Type, UInt32Type, UInt64Type};
use engine::{Artifact, Context, Outputs, ProgressSink, ResumeStore, StageKind};
use geometry::Grid;
use stages::artifacts::voxels::Voxels;
use stages::gan::pg_finetune::{
    DiscriminatorParam, PgFinetune, PgFinetuneParams, QualityModeParam, SurrogateMode,
    SurrogateParams, WeightsParam,
};
use stages::gan::sample::{Sample, SampleParams};
use stages::gan::train_gan::{TrainGan, TrainGanParams};

const RES: usize = 16;

/// Boxes of random size at random places: a prior the tiny GAN can take a few steps on.
fn prior(count: u32) -> Artifact {
    let grids = (0..count)
        .map(|id| {
            let (lo, hi) = (2 + (id as usize % 4), 9 + (id as usize * 7 % 5));
            let mut bits = vec![false; RES * RES * RES];
            for z in lo..hi {
                for y in lo..hi {
                    for x in 4..12 {
                        bits[x + RES * (y + RES * z)] = true;
                    }
                }
            }
            (id, Grid::from_vec(RES, bits).unwrap())
        })
        .collect();
    Artifact::Table(Voxels::Occupancy { resolution: RES, grids }.to_table().unwrap())
}

fn tiny(iterations: u64) -> TrainGanParams {
    TrainGanParams {
        iterations,
        batch_size: 4,
        lr_d: 1e-3,
        z_dim: 8,
        g_widths: vec![8, 4],
        d_widths: vec![4, 8],
        mbd_kernels: 4,
        mbd_kernel_dim: 2,
        ..TrainGanParams::default()
    }
}

fn run<K: StageKind>(params: &K::Params, inputs: Vec<(&str, Artifact)>, seed: u64) -> Outputs {
    K::validate(params).unwrap();
    let ctx = Context::for_test(inputs.into_iter().map(|(k, v)| (k.to_string(), v)), seed);
    let mut out = K::run(params, &ctx).unwrap();
    // Tables the stage wrote in parts (`Context::table_writer`), decoded.
    for port in ctx.written_outputs() {
        let bytes = ctx.take_written(&port).unwrap();
        let (table, _) = engine::artifact::parquet_to_table(bytes).unwrap();
        out.insert(port, Artifact::Table(table));
    }
    out
}

fn fails<K: StageKind>(params: &K::Params, inputs: Vec<(&str, Artifact)>) -> String {
    let ctx = Context::for_test(inputs.into_iter().map(|(k, v)| (k.to_string(), v)), 1);
    K::run(params, &ctx).expect_err("the stage should fail").to_string()
}

fn file(out: &Outputs, port: &str) -> Vec<u8> {
    match &out[port] {
        Artifact::File(bytes) => bytes.clone(),
        Artifact::Table(_) => panic!("{port} is a table"),
    }
}

fn table(out: &Outputs, port: &str) -> RecordBatch {
    match &out[port] {
        Artifact::Table(t) => t.clone(),
        Artifact::File(_) => panic!("{port} is a file"),
    }
}

fn iterations(log: &RecordBatch) -> Vec<u64> {
    log.column_by_name("iteration").unwrap().as_primitive::<UInt64Type>().values().to_vec()
}

#[test]
fn train_then_resume_logs_the_iterations_and_equals_training_straight() {
    let first = run::<TrainGan>(&tiny(2), vec![("data", prior(8))], 5);
    assert_eq!(iterations(&table(&first, "log")), [1, 2]);
    let resumed = run::<TrainGan>(
        &tiny(2),
        vec![("data", prior(8)), ("resume", Artifact::File(file(&first, "checkpoint")))],
        5,
    );
    assert_eq!(iterations(&table(&resumed, "log")), [3, 4]);
    let straight = run::<TrainGan>(&tiny(4), vec![("data", prior(8))], 5);
    assert_eq!(file(&resumed, "checkpoint"), file(&straight, "checkpoint"));
    // Both outputs of a run are byte-identical the second time (no wall times in the log).
    let again = run::<TrainGan>(&tiny(2), vec![("data", prior(8))], 5);
    assert_eq!(file(&again, "checkpoint"), file(&first, "checkpoint"));
    let bytes =
        |t: RecordBatch| engine::artifact::table_to_parquet(&t, &stages::artifacts::LOG).unwrap();
    assert_eq!(bytes(table(&again, "log")), bytes(table(&first, "log")));
    // Another seed is another run.
    let other = run::<TrainGan>(&tiny(2), vec![("data", prior(8))], 6);
    assert_ne!(file(&other, "checkpoint"), file(&first, "checkpoint"));
}

#[test]
fn resuming_with_other_widths_or_resolution_is_refused_with_both_sides() {
    let first = run::<TrainGan>(&tiny(1), vec![("data", prior(8))], 5);
    let ck = || Artifact::File(file(&first, "checkpoint"));
    let wider = TrainGanParams { g_widths: vec![16, 4], ..tiny(1) };
    let message = fails::<TrainGan>(&wider, vec![("data", prior(8)), ("resume", ck())]);
    assert!(
        message.contains("g_widths [8, 4]") && message.contains("g_widths [16, 4]"),
        "{message}"
    );
    // 8³ data against a 16³ checkpoint.
    let small = Artifact::Table(
        Voxels::Occupancy {
            resolution: 8,
            grids: vec![(0, Grid::from_vec(8, vec![true; 512]).unwrap())],
        }
        .to_table()
        .unwrap(),
    );
    let message = fails::<TrainGan>(&tiny(1), vec![("data", small), ("resume", ck())]);
    assert!(message.contains("8³") && message.contains("16³"), "{message}");
    // A file that is not a checkpoint.
    let message = fails::<TrainGan>(
        &tiny(1),
        vec![("data", prior(8)), ("resume", Artifact::File(b"junk".to_vec()))],
    );
    assert!(message.contains("resume"), "{message}");
}

#[test]
fn parameters_are_checked_by_name() {
    let path = |p: TrainGanParams| TrainGan::validate(&p).unwrap_err().path;
    assert_eq!(path(TrainGanParams { batch_size: 1, ..tiny(1) }), "batch_size");
    assert_eq!(path(TrainGanParams { d_widths: vec![4], ..tiny(1) }), "g_widths");
    assert_eq!(path(TrainGanParams { z_dim: 0, ..tiny(1) }), "z_dim");
    assert_eq!(path(TrainGanParams { d_accuracy_gate: 1.5, ..tiny(1) }), "d_accuracy_gate");
    let bad = PgFinetuneParams { batch_size: 1, ..PgFinetuneParams::default() };
    assert_eq!(PgFinetune::validate(&bad).unwrap_err().path, "batch_size");
    let pg = PgFinetuneParams::default;
    let path = |p: PgFinetuneParams| PgFinetune::validate(&p).unwrap_err().path;
    assert_eq!(path(PgFinetuneParams { beta: 0.0, ..pg() }), "beta");
    assert_eq!(path(PgFinetuneParams { baseline_decay: 1.0, ..pg() }), "baseline_decay");
    let s = |f: fn(&mut SurrogateParams)| {
        let mut p = pg();
        f(&mut p.surrogate);
        path(p)
    };
    assert_eq!(s(|s| s.widths = vec![]), "surrogate.widths");
    assert_eq!(s(|s| s.lr = -1.0), "surrogate.lr");
    assert_eq!(s(|s| s.steps = 0), "surrogate.steps");
    assert_eq!(s(|s| s.blend = 1.5), "surrogate.blend");
    // The variants parse by name, and the defaults are Algorithm 1's.
    let p: PgFinetuneParams = serde_json::from_value(serde_json::json!({
        "weights": "constant", "d_update": "gated", "discriminator": "importance",
        "quality_mode": "eval", "surrogate": { "mode": "blend", "widths": [4] }
    }))
    .unwrap();
    assert_eq!(p.weights, WeightsParam::Constant);
    assert_eq!(p.surrogate.mode, SurrogateMode::Blend);
    assert!(serde_json::from_value::<PgFinetuneParams>(serde_json::json!({ "weights": "fair" }))
        .is_err());
    let d = pg().options();
    assert_eq!(
        (d.weights, d.d_update, d.discriminator),
        (gan::Weights::Paper, gan::DUpdate::Always, gan::DLoss::Plain)
    );
    assert_eq!(d.quality_mode, gan::QualityMode::Train);
    assert!(d.surrogate.is_none());
    let bad = SampleParams { batch_size: 0, ..SampleParams::default() };
    assert_eq!(Sample::validate(&bad).unwrap_err().path, "batch_size");
    // The quality block parses by kind, with its own parameters.
    let p: PgFinetuneParams = serde_json::from_value(
        serde_json::json!({ "quality": { "kind": "occupancy", "threshold": 0.3 } }),
    )
    .unwrap();
    assert_eq!(p.quality, stages::gan::quality::Quality::Occupancy { threshold: 0.3 });
    let err = serde_json::from_value::<PgFinetuneParams>(
        serde_json::json!({ "quality": { "kind": "beauty" } }),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("beauty"), "{err}");
}

#[test]
fn finetune_logs_the_quality_and_sampling_does_not_depend_on_the_batch() {
    let warm = run::<TrainGan>(&tiny(2), vec![("data", prior(8))], 3);
    let ck = || Artifact::File(file(&warm, "checkpoint"));
    let pg = PgFinetuneParams { iterations: 2, batch_size: 4, ..PgFinetuneParams::default() };
    let out = run::<PgFinetune>(&pg, vec![("checkpoint", ck()), ("data", prior(8))], 3);
    let log = table(&out, "log");
    assert_eq!(iterations(&log), [3, 4]);
    let quality = log.column_by_name("quality_mean").unwrap().as_primitive::<Float64Type>();
    assert!(quality.iter().all(|q| q.is_some_and(|q| (0.0..=1.0).contains(&q))), "{quality:?}");
    let f64s = |name: &str| -> Vec<Option<f64>> {
        log.column_by_name(name).unwrap().as_primitive::<Float64Type>().iter().collect()
    };
    assert!(f64s("effective_batch").iter().all(|e| e.is_some_and(|e| e > 0.0 && e <= 4.0)));
    // The paper's weights clip at 0 and 2, so their mean is near 1, not exactly 1.
    assert!(f64s("weight_mean").iter().all(|w| w.is_some_and(|w| w > 0.0 && w <= 2.0)));
    assert!(f64s("surrogate_corr").iter().all(Option::is_none));
    let updated = log.column_by_name("d_updated").unwrap().as_boolean().values().count_set_bits();
    assert_eq!(updated, 2, "the discriminator updates every iteration by default");
    let sample = |batch_size| {
        let p = SampleParams { count: 5, batch_size, ..SampleParams::default() };
        table(
            &run::<Sample>(&p, vec![("checkpoint", Artifact::File(file(&out, "checkpoint")))], 9),
            "voxels",
        )
    };
    let (a, b) = (sample(2), sample(5));
    let values = |t: &RecordBatch| match Voxels::from_table(t).unwrap() {
        Voxels::Density { grids, .. } => {
            grids.into_iter().flat_map(|(_, g)| g.as_slice().to_vec()).collect::<Vec<f32>>()
        }
        Voxels::Occupancy { .. } => panic!("samples are densities"),
    };
    let diff = values(&a).iter().zip(values(&b)).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert_eq!(a, b, "max difference {diff}");
    let ids = a.column_by_name("id").unwrap().as_primitive::<UInt32Type>().values().to_vec();
    assert_eq!(ids, [0, 1, 2, 3, 4]);
    match Voxels::from_table(&a).unwrap() {
        Voxels::Density { resolution, grids } => {
            assert_eq!(resolution, RES);
            assert!(grids
                .iter()
                .all(|(_, g)| g.as_slice().iter().all(|v| (0.0..=1.0).contains(v))));
        }
        Voxels::Occupancy { .. } => panic!("samples are densities"),
    }
}

/// Keeps every state a run saves, and offers `offer` as the state to resume from.
#[derive(Default)]
struct Saves {
    saved: Mutex<Vec<Vec<u8>>>,
    offer: Option<Vec<u8>>,
}

impl ResumeStore for Saves {
    fn load(&self) -> Option<Vec<u8>> {
        self.offer.clone()
    }
    fn save(&self, state: &[u8]) -> Result<(), String> {
        self.saved.lock().unwrap().push(state.to_vec());
        Ok(())
    }
}

/// Counts the iterations a run does itself, and keeps its other messages.
#[derive(Default)]
struct Steps {
    ran: AtomicU64,
    notes: Mutex<Vec<String>>,
}

impl ProgressSink for Steps {
    fn set_total(&self, _total: u64) {}
    fn advance(&self, _delta: u64) {}
    fn message(&self, text: &str) {
        if text.starts_with("it ") {
            self.ran.fetch_add(1, Ordering::Relaxed);
        } else {
            self.notes.lock().unwrap().push(text.to_string());
        }
    }
}

/// `K` on `inputs`, saving after every iteration into (and resuming from) `saves`.
fn run_saving<K: StageKind>(
    params: &K::Params,
    inputs: &[(&str, Artifact)],
    saves: Saves,
) -> (Outputs, Arc<Saves>, Arc<Steps>) {
    let (saves, steps) = (Arc::new(saves), Arc::new(Steps::default()));
    let inputs = inputs.iter().map(|(k, v)| (k.to_string(), Arc::new(v.clone()))).collect();
    let ctx = Context::new(inputs, 5, steps.clone(), std::env::temp_dir())
        .with_resume(saves.clone(), Duration::ZERO);
    (K::run(params, &ctx).unwrap(), saves, steps)
}

fn log_bytes(out: &Outputs) -> Vec<u8> {
    engine::artifact::table_to_parquet(&table(out, "log"), &stages::artifacts::LOG).unwrap()
}

#[test]
fn an_interrupted_training_resumes_from_any_save_to_the_uninterrupted_outputs() {
    let data = [("data", prior(8))];
    let (straight, saves, steps) = run_saving::<TrainGan>(&tiny(4), &data, Saves::default());
    let saved = saves.saved.lock().unwrap().clone();
    assert_eq!(saved.len(), 3, "a save after every iteration but the last");
    assert_eq!(steps.ran.load(Ordering::Relaxed), 4);
    for (k, state) in saved.into_iter().enumerate() {
        let offer = Saves { offer: Some(state), ..Saves::default() };
        let (resumed, _, steps) = run_saving::<TrainGan>(&tiny(4), &data, offer);
        assert_eq!(
            steps.ran.load(Ordering::Relaxed),
            3 - k as u64,
            "iterations left after {}",
            k + 1
        );
        let notes = steps.notes.lock().unwrap().clone();
        assert_eq!(notes, [format!("resuming an interrupted run after {} of 4 iterations", k + 1)]);
        assert_eq!(file(&resumed, "checkpoint"), file(&straight, "checkpoint"), "after {}", k + 1);
        assert_eq!(log_bytes(&resumed), log_bytes(&straight), "after {}", k + 1);
    }
}

#[test]
fn an_interrupted_finetune_resumes_with_its_quality_log() {
    let warm = run::<TrainGan>(&tiny(2), vec![("data", prior(8))], 3);
    let inputs = [("checkpoint", Artifact::File(file(&warm, "checkpoint"))), ("data", prior(8))];
    let pg = PgFinetuneParams { iterations: 3, batch_size: 4, ..PgFinetuneParams::default() };
    let (straight, saves, _) = run_saving::<PgFinetune>(&pg, &inputs, Saves::default());
    let state = saves.saved.lock().unwrap()[0].clone();
    let (resumed, _, steps) =
        run_saving::<PgFinetune>(&pg, &inputs, Saves { offer: Some(state), ..Saves::default() });
    assert_eq!(steps.ran.load(Ordering::Relaxed), 2);
    assert_eq!(file(&resumed, "checkpoint"), file(&straight, "checkpoint"));
    assert_eq!(log_bytes(&resumed), log_bytes(&straight));
    let log = table(&resumed, "log");
    assert_eq!(iterations(&log), [3, 4, 5]);
    assert_eq!(log.column_by_name("quality_std").unwrap().null_count(), 0);
}

#[test]
fn a_saved_state_that_does_not_fit_the_run_is_ignored() {
    let data = [("data", prior(8))];
    let (straight, _, _) = run_saving::<TrainGan>(&tiny(2), &data, Saves::default());
    let (_, longer, _) = run_saving::<TrainGan>(&tiny(4), &data, Saves::default());
    let past_the_end = longer.saved.lock().unwrap()[2].clone();
    let mut truncated = longer.saved.lock().unwrap()[0].clone();
    truncated.pop();
    for (what, state) in
        [("past the end", past_the_end), ("truncated", truncated), ("junk", b"junk".to_vec())]
    {
        let offer = Saves { offer: Some(state), ..Saves::default() };
        let (out, _, steps) = run_saving::<TrainGan>(&tiny(2), &data, offer);
        assert_eq!(steps.ran.load(Ordering::Relaxed), 2, "{what}: starts from the beginning");
        let notes = steps.notes.lock().unwrap().clone();
        assert!(notes.len() == 1 && notes[0].starts_with("not resuming"), "{what}: {notes:?}");
        assert_eq!(file(&out, "checkpoint"), file(&straight, "checkpoint"), "{what}");
    }
}

fn finetune(params: PgFinetuneParams, seed: u64) -> Outputs {
    let warm = run::<TrainGan>(&tiny(2), vec![("data", prior(8))], 3);
    run::<PgFinetune>(
        &params,
        vec![("checkpoint", Artifact::File(file(&warm, "checkpoint"))), ("data", prior(8))],
        seed,
    )
}

fn pg(iterations: u64) -> PgFinetuneParams {
    PgFinetuneParams { iterations, batch_size: 4, ..PgFinetuneParams::default() }
}

/// The shipped pipelines' plain branch is `pg_finetune` with `weights: constant`: the quality
/// function it computes and logs, and the discriminator's weighting, change nothing else.
#[test]
fn a_constant_weight_finetune_is_the_plain_continuation_whatever_it_scores() {
    let constant = PgFinetuneParams { weights: WeightsParam::Constant, ..pg(2) };
    let base = file(&finetune(constant.clone(), 4), "checkpoint");
    let components: stages::gan::quality::Quality =
        serde_json::from_value(serde_json::json!({ "kind": "components" })).unwrap();
    for (what, p) in [
        ("components quality", PgFinetuneParams { quality: components, ..constant.clone() }),
        (
            "weighted D",
            PgFinetuneParams { discriminator: DiscriminatorParam::Weighted, ..constant.clone() },
        ),
        (
            "importance D",
            PgFinetuneParams { discriminator: DiscriminatorParam::Importance, ..constant.clone() },
        ),
    ] {
        assert_eq!(file(&finetune(p, 4), "checkpoint"), base, "{what}");
    }
    assert_ne!(file(&finetune(pg(2), 4), "checkpoint"), base, "paper weights train differently");
}

fn carrying(iterations: u64) -> PgFinetuneParams {
    PgFinetuneParams {
        weights: WeightsParam::Advantage,
        quality_mode: QualityModeParam::Train,
        discriminator: DiscriminatorParam::Importance,
        surrogate: SurrogateParams {
            mode: SurrogateMode::Replace,
            widths: vec![2],
            warmup: 1,
            ..SurrogateParams::default()
        },
        ..pg(iterations)
    }
}

#[test]
fn an_interrupted_finetune_with_a_baseline_and_a_surrogate_resumes_exactly() {
    let warm = run::<TrainGan>(&tiny(2), vec![("data", prior(8))], 3);
    let inputs = [("checkpoint", Artifact::File(file(&warm, "checkpoint"))), ("data", prior(8))];
    let p = carrying(4);
    let (straight, saves, _) = run_saving::<PgFinetune>(&p, &inputs, Saves::default());
    let saved = saves.saved.lock().unwrap().clone();
    assert_eq!(saved.len(), 3);
    let log = table(&straight, "log");
    let corr = log.column_by_name("surrogate_corr").unwrap();
    assert_eq!(corr.null_count(), 1, "the surrogate predicts from its second batch on");
    for (k, state) in saved.into_iter().enumerate() {
        let (resumed, _, steps) =
            run_saving::<PgFinetune>(&p, &inputs, Saves { offer: Some(state), ..Saves::default() });
        assert_eq!(steps.ran.load(Ordering::Relaxed), 3 - k as u64);
        assert_eq!(file(&resumed, "checkpoint"), file(&straight, "checkpoint"), "after {}", k + 1);
        assert_eq!(log_bytes(&resumed), log_bytes(&straight), "after {}", k + 1);
    }
    // A state saved by another variant (no surrogate) does not fit, and is not used.
    let (_, other, _) = run_saving::<PgFinetune>(&pg(4), &inputs, Saves::default());
    let foreign = other.saved.lock().unwrap()[1].clone();
    let (out, _, steps) =
        run_saving::<PgFinetune>(&p, &inputs, Saves { offer: Some(foreign), ..Saves::default() });
    assert_eq!(steps.ran.load(Ordering::Relaxed), 4);
    assert!(steps.notes.lock().unwrap()[0].starts_with("not resuming"));
    assert_eq!(file(&out, "checkpoint"), file(&straight, "checkpoint"));
}
