//! The `video_metrics` stage kind: PSNR and SSIM of every predicted frame against the true frame,
//! and of the identity baseline (the last observed frame repeated), averaged per model, probe,
//! split and step (`specs/video.md`, "Evaluation"). The metrics are scikit-image's, see
//! `video::metrics`.
//!
//! The identity baseline is computed once for every distinct `(seq_id, context_t, t, step)` of
//! the predictions, with model `identity` and probe `true`; a table mixing models that predict
//! from different contexts gets one identity mean over all of them per step, so such models are
//! better scored by separate `video_metrics` stages.

use std::collections::{BTreeMap, BTreeSet};

use engine::{Artifact, Context, Outputs, Port, StageError, StageKind};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use video::metrics::{psnr, Ssim};

use super::frames::{FramesView, FRAMES};
use super::metrics::{self, MetricRow, METRICS};
use super::predictions::{PredictionsView, PREDICTIONS};

/// The `video_metrics` kind.
pub struct VideoMetrics;

/// The `with:` block of `video_metrics` (nothing to set: the metrics are fixed by the spec).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct VideoMetricsParams {}

/// What the means are taken over: model, probe, split, step.
type Group = (String, String, String, u16);

/// One comparison: a predicted (or identity) image against the truth.
struct Pair<'a> {
    group: Group,
    test: &'a [u8],
    truth: &'a [u8],
}

/// PSNR and SSIM of every pair, in parallel, in pair order.
fn score(pairs: &[Pair], n: usize) -> Vec<(f64, f64)> {
    pairs
        .par_iter()
        .map_init(Ssim::default, |ssim, p| {
            let s = ssim
                .ssim(p.truth, p.test, n, n, 3)
                .expect("checked sizes: this is a bug in pipeline");
            (psnr(p.truth, p.test), s)
        })
        .collect()
}

/// Means per group, summed in pair order (so the result does not depend on the threads).
fn means(pairs: &[Pair], scores: &[(f64, f64)]) -> Vec<MetricRow> {
    let mut acc: BTreeMap<&Group, (f64, f64, u32)> = BTreeMap::new();
    for (p, &(ps, ss)) in pairs.iter().zip(scores) {
        let e = acc.entry(&p.group).or_insert((0.0, 0.0, 0));
        e.0 += ps;
        e.1 += ss;
        e.2 += 1;
    }
    acc.into_iter()
        .map(|((model, probe, split, step), (ps, ss, n))| MetricRow {
            model: model.clone(),
            probe: probe.clone(),
            split: split.clone(),
            step: *step,
            psnr: ps / n as f64,
            ssim: ss / n as f64,
            n,
        })
        .collect()
}

impl StageKind for VideoMetrics {
    type Params = VideoMetricsParams;
    const KIND: &'static str = "video_metrics";
    const VERSION: u32 = 1;
    const DOC: &'static str = "PSNR and SSIM per predicted step against the true frames (scikit-image's definitions), with the identity baseline, means per model, probe, split and step";
    const INPUTS: &'static [Port] = &[
        Port::new("frames", FRAMES, "the true frames (push_sim)"),
        Port::variadic(
            "predictions",
            PREDICTIONS,
            "predicted frames (predict_video), any number under names of your choosing, each model in one of them",
        ),
    ];
    const OUTPUTS: &'static [Port] =
        &[Port::new("metrics", METRICS, "model, probe, split, step, psnr, ssim, n")];

    fn run(_: &VideoMetricsParams, ctx: &Context) -> Result<Outputs, StageError> {
        let frames_table = ctx.table("frames")?;
        let frames = FramesView::new(frames_table)
            .map_err(|e| StageError::bad_input("frames", e.to_string()))?;
        if frames.resolution < video::metrics::WINDOW {
            return Err(StageError::bad_input(
                "frames",
                "images are smaller than the 11x11 SSIM window",
            ));
        }
        let names: Vec<String> =
            ctx.inputs().map(|(n, _)| n.to_string()).filter(|n| n != "frames").collect();
        let mut tables = Vec::with_capacity(names.len());
        for name in &names {
            tables.push((name.as_str(), ctx.table(name)?));
        }
        let mut pairs = Vec::new();
        let mut identity = BTreeSet::new();
        let mut owner: BTreeMap<String, &str> = BTreeMap::new();
        for (port, table) in tables {
            let preds = PredictionsView::new(table)
                .map_err(|e| StageError::bad_input(port, e.to_string()))?;
            if preds.resolution != frames.resolution {
                return Err(StageError::bad_input(
                    port,
                    format!(
                        "images are {0}x{0} but the frames are {1}x{1}",
                        preds.resolution, frames.resolution
                    ),
                ));
            }
            for model in preds.model.iter().flatten().collect::<BTreeSet<_>>() {
                if let Some(other) = owner.insert(model.to_string(), port) {
                    return Err(StageError::bad_input(
                        port,
                        format!("model `{model}` is also in input `{other}`: name the variants apart (predict_video's `name`)"),
                    ));
                }
            }
            collect_pairs(&preds, &frames, port, &mut pairs, &mut identity)?;
        }
        for (_, _, _, step, truth, context, split) in identity {
            pairs.push(Pair {
                group: ("identity".to_string(), "true".to_string(), split, step),
                test: frames.image(context),
                truth: frames.image(truth),
            });
        }
        ctx.progress().set_total(pairs.len() as u64);
        let scores = score(&pairs, frames.resolution);
        ctx.progress().advance(pairs.len() as u64);
        let table = metrics::to_table(&means(&pairs, &scores));
        Ok(Outputs::from([("metrics".to_string(), Artifact::Table(table))]))
    }
}

/// The identity baseline's distinct comparisons: seq_id, context_t, t, step, truth row,
/// context row, split.
type Identity = BTreeSet<(u32, u16, u16, u16, usize, usize, String)>;

/// The pairs of one predictions table (read from input `port`) and its identity comparisons.
fn collect_pairs<'a>(
    preds: &PredictionsView<'a>,
    frames: &FramesView<'a>,
    port: &str,
    pairs: &mut Vec<Pair<'a>>,
    identity: &mut Identity,
) -> Result<(), StageError> {
    let find = |row: usize, seq: u32, t: u16| {
        frames.row(seq, t).ok_or_else(|| {
            StageError::bad_input(
                port,
                format!("row {row}: no frame (seq_id {seq}, t {t}) in `frames`"),
            )
        })
    };
    for row in 0..preds.len() {
        let (seq, ctx_t, t, step) = (
            preds.seq_id.value(row),
            preds.context_t.value(row),
            preds.t.value(row),
            preds.step.value(row),
        );
        let truth = find(row, seq, t)?;
        let context = find(row, seq, ctx_t)?;
        let split = frames.split(truth).to_string();
        pairs.push(Pair {
            group: (
                preds.model.value(row).to_string(),
                preds.probe.value(row).to_string(),
                split.clone(),
                step,
            ),
            test: preds.image.value(row),
            truth: frames.image(truth),
        });
        identity.insert((seq, ctx_t, t, step, truth, context, split));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::video::frames;
    use crate::video::predictions::{self, Prediction};
    use arrow::array::{AsArray, Float64Array};
    use arrow::datatypes::{Float64Type, UInt32Type};
    use video::sim::{simulate, SimConfig, Split};

    /// Two short sequences of the simulator, as a frames table.
    fn frames_table() -> arrow::record_batch::RecordBatch {
        let c = SimConfig { length: 6, split: Split::TestSeen, ..SimConfig::default() };
        let seqs: Vec<_> = (0..2).map(|id| (id, simulate(&c, 3, id))).collect();
        frames::to_table(64, "test_seen", &seqs, BTreeMap::new())
    }

    fn run(
        preds: arrow::record_batch::RecordBatch,
        frames: arrow::record_batch::RecordBatch,
    ) -> Result<arrow::record_batch::RecordBatch, StageError> {
        run_many(vec![("predictions", preds)], frames)
    }

    fn run_many(
        preds: Vec<(&str, arrow::record_batch::RecordBatch)>,
        frames: arrow::record_batch::RecordBatch,
    ) -> Result<arrow::record_batch::RecordBatch, StageError> {
        let registry = crate::registry();
        let stage = registry.get("video_metrics").unwrap();
        let resolved = stage.resolve(&serde_json::json!({})).unwrap();
        let mut inputs: Vec<(String, Artifact)> =
            preds.into_iter().map(|(n, t)| (n.to_string(), Artifact::Table(t))).collect();
        inputs.push(("frames".to_string(), Artifact::Table(frames)));
        let out = stage.run(&resolved, &Context::for_test(inputs, 0))?;
        match &out["metrics"] {
            Artifact::Table(t) => Ok(t.clone()),
            other => panic!("not a table: {other:?}"),
        }
    }

    #[test]
    fn perfect_predictions_and_identity_against_direct_computation() {
        let ft = frames_table();
        let view = FramesView::new(&ft).unwrap();
        // A "perfect" model predicting frames 2 and 3 from context 1, and a model that predicts
        // the context frame (which must score exactly like identity).
        let mut rows = Vec::new();
        for seq in 0..2 {
            for step in 1..=2u16 {
                let t = 1 + step;
                let truth = view.image(view.row(seq, t).unwrap()).to_vec();
                let context = view.image(view.row(seq, 1).unwrap()).to_vec();
                let p = |model: &str, image: Vec<u8>| Prediction {
                    model: model.into(),
                    probe: "true".into(),
                    seq_id: seq,
                    context_t: 1,
                    t,
                    step,
                    image,
                };
                rows.push(p("perfect", truth));
                rows.push(p("copy", context));
            }
        }
        let table = run(predictions::to_table(64, &rows), ft.clone()).unwrap();
        let models: Vec<&str> =
            table.column(0).as_string::<i32>().iter().map(|v| v.unwrap()).collect();
        assert_eq!(models, ["copy", "copy", "identity", "identity", "perfect", "perfect"]);
        let psnr = table.column(4).as_primitive::<Float64Type>();
        let ssim = table.column(5).as_primitive::<Float64Type>();
        let n = table.column(6).as_primitive::<UInt32Type>();
        assert!(n.values().iter().all(|&v| v == 2));
        // Perfect: SSIM 1 and infinite PSNR; copy equals identity exactly.
        assert_eq!(psnr.value(4), f64::INFINITY);
        assert!((ssim.value(4) - 1.0).abs() < 1e-12);
        for step in 0..2 {
            assert_eq!(psnr.value(step), psnr.value(2 + step));
            assert_eq!(ssim.value(step), ssim.value(2 + step));
        }
        // Identity at step 1 against a direct computation.
        let direct: Vec<(f64, f64)> = (0..2)
            .map(|seq| {
                let a = view.image(view.row(seq, 2).unwrap());
                let b = view.image(view.row(seq, 1).unwrap());
                (video::metrics::psnr(a, b), video::metrics::ssim(a, b, 64, 64, 3).unwrap())
            })
            .collect();
        let mean =
            |k: usize| direct.iter().map(|d| if k == 0 { d.0 } else { d.1 }).sum::<f64>() / 2.0;
        assert!((psnr.value(2) - mean(0)).abs() < 1e-12);
        assert!((ssim.value(2) - mean(1)).abs() < 1e-12);
        let _: &Float64Array = psnr;
        assert_eq!(table.schema_ref().metadata()["pixel_convention"], metrics::PIXEL_CONVENTION);
        let splits: Vec<&str> =
            table.column(2).as_string::<i32>().iter().map(|v| v.unwrap()).collect();
        assert!(splits.iter().all(|&s| s == "test_seen"));
    }

    #[test]
    fn models_in_separate_inputs_share_one_identity_and_may_not_repeat() {
        let ft = frames_table();
        let view = FramesView::new(&ft).unwrap();
        let table = |model: &str| {
            let rows: Vec<Prediction> = (0..2u32)
                .map(|seq| Prediction {
                    model: model.into(),
                    probe: "true".into(),
                    seq_id: seq,
                    context_t: 1,
                    t: 3,
                    step: 1,
                    image: view.image(view.row(seq, 3).unwrap()).to_vec(),
                })
                .collect();
            predictions::to_table(64, &rows)
        };
        let both = run_many(vec![("a", table("one")), ("b", table("two"))], ft.clone()).unwrap();
        let models: Vec<&str> =
            both.column(0).as_string::<i32>().iter().map(|v| v.unwrap()).collect();
        assert_eq!(models, ["identity", "one", "two"]);
        assert_eq!(both.column(6).as_primitive::<UInt32Type>().value(0), 2);
        let err = run_many(vec![("a", table("one")), ("b", table("one"))], ft).unwrap_err();
        assert!(err.to_string().contains("model `one` is also in input `a`"), "{err}");
    }

    #[test]
    fn a_prediction_without_its_frame_is_a_bad_input() {
        let ft = frames_table();
        let rows = vec![Prediction {
            model: "m".into(),
            probe: "true".into(),
            seq_id: 9,
            context_t: 0,
            t: 1,
            step: 1,
            image: vec![0; 64 * 64 * 3],
        }];
        let err = run(predictions::to_table(64, &rows), ft).unwrap_err();
        assert!(err.to_string().contains("no frame (seq_id 9, t 1)"), "{err}");
        let small = predictions::to_table(
            32,
            &[Prediction { image: vec![0; 32 * 32 * 3], ..rows[0].clone() }],
        );
        assert!(run(small, frames_table()).unwrap_err().to_string().contains("32x32"));
    }

    #[test]
    fn identical_with_one_or_two_threads() {
        let ft = frames_table();
        let view = FramesView::new(&ft).unwrap();
        let rows: Vec<Prediction> = (0..2u32)
            .flat_map(|seq| {
                let view = &view;
                (1..=4u16).map(move |step| Prediction {
                    model: "noisy".into(),
                    probe: "true".into(),
                    seq_id: seq,
                    context_t: 1,
                    t: 1 + step,
                    step,
                    image: view
                        .image(view.row(seq, 1 + step).unwrap())
                        .iter()
                        .map(|v| v.wrapping_add(step as u8 * 3))
                        .collect(),
                })
            })
            .collect();
        let pt = predictions::to_table(64, &rows);
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        let one = pool(1).install(|| run(pt.clone(), ft.clone()).unwrap());
        let two = pool(2).install(|| run(pt.clone(), ft.clone()).unwrap());
        assert_eq!(one, two);
    }
}
