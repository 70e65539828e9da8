//! The training stage kinds as the engine calls them (`validate`, then `run` on a context):
//! `train_gan` (fresh and resumed), `pg_finetune` and `sample`, on a tiny 16³ prior.

use arrow::array::{AsArray, RecordBatch};
use arrow::datatypes::{Float64Type, UInt32Type, UInt64Type};
use engine::{Artifact, Context, Outputs, StageKind};
use geometry::Grid;
use stages::artifacts::voxels::Voxels;
use stages::pg_finetune::{PgFinetune, PgFinetuneParams};
use stages::sample::{Sample, SampleParams};
use stages::train_gan::{TrainGan, TrainGanParams};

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
    K::run(params, &ctx).unwrap()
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
    let bad = SampleParams { batch_size: 0, ..SampleParams::default() };
    assert_eq!(Sample::validate(&bad).unwrap_err().path, "batch_size");
    // The quality block parses by kind, with its own parameters.
    let p: PgFinetuneParams = serde_json::from_value(
        serde_json::json!({ "quality": { "kind": "occupancy", "threshold": 0.3 } }),
    )
    .unwrap();
    assert_eq!(p.quality, stages::quality::Quality::Occupancy { threshold: 0.3 });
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
