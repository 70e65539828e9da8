//! One full training iteration and one finetune iteration against PyTorch (issue 17, point 3):
//! the numbers in `fixtures/torch_step/` were written once by `tools/torch_gan_step.py`, an
//! independent PyTorch implementation of the specification, from the same starting checkpoint
//! and the same batches. Compared: both losses and the mean D outputs, the gradient of every
//! learned tensor, every weight and Adam's second moment after the step, the batch-norm running
//! statistics, the generator's evaluation-mode samples and the discriminator's evaluation-mode
//! logits (and, for the finetune, the quality statistics and the weights' summaries).
//!
//! The expected numbers are PyTorch's in float64 from float32 inputs, that is the exact answer;
//! our float32 result must be within [`TOL`] of it in the measure of [`rel_err`].
//!
//! The gradients are those the iteration itself handed to Adam, read back from the first
//! moments in the checkpoint after the step: m₁ = β₁m₀ + (1 − β₁)g, so g = (m₁ − β₁m₀)/(1 − β₁)
//! (with β₁ = 0.5 and m₀ = 0 this is exact in floating point).
//!
//! One gradient is held to another measure: the generator's output bias gets the sum of the
//! loss gradient δ over every output voxel of the batch, m·r³ terms of both signs that cancel
//! (Σ|δ| / |Σδ| is 4790 in `train_a`, 503 in `train_b`, 171 in `pg`, recorded by the script as
//! `output_bias_condition`). Float32 cannot give that sum to 1e-5 of itself — PyTorch's own
//! float32 run is 1.3e-5 off in `train_a` — so its error is measured against Σ|δ|, the
//! standard measure for a sum: |a − b| / Σ|δ| = [`rel_err`] / condition.
//!
//! Adam's second moments are compared in every case: after a first step (`train_a`, `train_b`)
//! v = (1 − β₂)g², which holds 1 − β₂ to 1e-5 — computed in float32, 1 − 0.999f32 is
//! 0.000999987, 1.3e-5 off PyTorch's 0.001, and so was v until `train::adam` took 1 − β₁ and
//! 1 − β₂ in float64 before the cast, as PyTorch does with its Python floats (issue 17); in the
//! finetune v₀ ≠ 0 dominates. After a first step the output bias's v = (1 − β₂)g² has twice its
//! gradient's relative error and is held to the same measure, against 2Σ|δ|.

use std::collections::BTreeMap;

use candle_core::{Device, Tensor};
use gan::model::Mode;
use gan::{Checkpoint, LogRow, PgOptions, PgState, Scored, TrainConfig, Trainer};
use safetensors::tensor::Dtype;
use safetensors::SafeTensors;
use serde_json::Value;

/// The largest relative error allowed for every compared quantity.
const TOL: f64 = 1e-5;

/// max |a − b| / max |b| over a tensor (`b` the expected values): the error relative to the
/// tensor's scale, so that elements near zero are held to the same absolute accuracy as the
/// large ones. A scalar is a one-element tensor: |a − b| / |b|.
fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let err = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    let scale = b.iter().map(|y| y.abs()).fold(0.0, f64::max);
    err / scale.max(1e-30)
}

/// The expected numbers of one case: tensors (as f64, with shapes) and the JSON metadata.
struct Expected {
    tensors: BTreeMap<String, (Vec<usize>, Vec<f64>)>,
    meta: Value,
}

impl Expected {
    fn parse(bytes: &[u8]) -> Self {
        let st = SafeTensors::deserialize(bytes).expect("fixture safetensors");
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            let values: Vec<f64> = match view.dtype() {
                Dtype::F32 => view
                    .data()
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                    .collect(),
                Dtype::U8 => view.data().iter().map(|&b| b as f64).collect(),
                other => panic!("fixture tensor `{name}` is {other:?}"),
            };
            tensors.insert(name, (view.shape().to_vec(), values));
        }
        let (_, header) = SafeTensors::read_metadata(bytes).expect("fixture header");
        let meta = header.metadata().as_ref().expect("fixture metadata")["fixture"].clone();
        Self { tensors, meta: serde_json::from_str(&meta).expect("fixture json") }
    }

    fn values(&self, name: &str) -> &[f64] {
        &self.tensors.get(name).unwrap_or_else(|| panic!("fixture lacks `{name}`")).1
    }

    fn tensor(&self, name: &str) -> Tensor {
        let (shape, v) = &self.tensors[name];
        let v: Vec<f32> = v.iter().map(|&x| x as f32).collect();
        Tensor::from_vec(v, shape.as_slice(), &Device::Cpu).unwrap()
    }

    fn scalar(&self, key: &str) -> f64 {
        self.meta["scalars"][key].as_f64().unwrap_or_else(|| panic!("fixture lacks `{key}`"))
    }

    fn config(&self) -> TrainConfig {
        let c = &self.meta["config"];
        let f = |k: &str| c[k].as_f64().unwrap();
        TrainConfig {
            batch_size: c["batch_size"].as_u64().unwrap() as usize,
            lr_g: f("lr_g"),
            lr_d: f("lr_d"),
            d_accuracy_gate: f("d_accuracy_gate"),
            real_label: f("real_label"),
        }
    }
}

/// Every comparison made, by quantity, so that a failure lists all of them at once.
#[derive(Default)]
struct Report {
    rows: Vec<(&'static str, String, f64)>,
    /// Printed, not checked.
    info: Vec<String>,
}

impl Report {
    fn add(&mut self, quantity: &'static str, name: impl Into<String>, a: &[f64], b: &[f64]) {
        self.rows.push((quantity, name.into(), rel_err(a, b)));
    }

    fn scalar(&mut self, quantity: &'static str, name: &str, a: f64, b: f64) {
        self.add(quantity, name, &[a], &[b]);
    }

    /// Fails listing every comparison over [`TOL`]; otherwise prints the worst per quantity.
    fn check(&self, case: &str) {
        let mut worst: BTreeMap<&str, (f64, &str)> = BTreeMap::new();
        for (q, name, e) in &self.rows {
            let w = worst.entry(q).or_insert((0.0, name));
            if *e >= w.0 {
                *w = (*e, name);
            }
        }
        for (q, (e, name)) in &worst {
            eprintln!("{case}: worst {q}: {e:.2e} ({name})");
        }
        for line in &self.info {
            eprintln!("{case}: {line}");
        }
        let bad: Vec<String> = self
            .rows
            .iter()
            .filter(|(_, _, e)| e.is_nan() || *e > TOL)
            .map(|(q, n, e)| format!("{q} {n}: {e:.2e}"))
            .collect();
        assert!(bad.is_empty(), "{case}: over {TOL:e} relative:\n{}", bad.join("\n"));
    }
}

fn load(case: &str, checkpoint: &[u8], expected: &[u8]) -> (Checkpoint, Expected) {
    let ck = Checkpoint::from_bytes(checkpoint).unwrap_or_else(|e| panic!("{case}: {e}"));
    (ck, Expected::parse(expected))
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

fn flat(t: &Tensor) -> Vec<f64> {
    f64s(&t.flatten_all().unwrap().to_vec1::<f32>().unwrap())
}

/// Compares the state after the iteration (weights, running statistics, step counts, the
/// gradients read back from Adam's moments, Adam's second moments) and the evaluation-mode
/// outputs.
fn compare_state(t: &mut Trainer, start: &Checkpoint, fx: &Expected, report: &mut Report) {
    let after = t.checkpoint().unwrap();
    let steps = &fx.meta["steps_after"];
    assert_eq!(after.generator_steps, steps["generator"].as_u64().unwrap());
    assert_eq!(after.discriminator_steps, steps["discriminator"].as_u64().unwrap());
    let beta1 = t.adam_g.config.beta1;
    let output_bias = format!("generator.deconv{}.bias", t.arch.layers());
    assert_eq!(beta1, t.adam_d.config.beta1);
    for (name, _) in t.arch.tensor_shapes() {
        let got = f64s(&after.tensors[&name].1);
        let stat = name.ends_with("running_mean") || name.ends_with("running_var");
        let quantity = if stat { "running statistic" } else { "updated weight" };
        report.add(quantity, &name, &got, fx.values(&format!("after.{name}")));
        if stat {
            continue;
        }
        let m1 = &after.tensors[&format!("adam.m.{name}")].1;
        let m0 = &start.tensors[&format!("adam.m.{name}")].1;
        let grad: Vec<f64> = m1
            .iter()
            .zip(m0)
            .map(|(&a, &b)| (a as f64 - beta1 * b as f64) / (1.0 - beta1))
            .collect();
        let v = f64s(&after.tensors[&format!("adam.v.{name}")].1);
        let want_v = fx.values(&format!("after.adam.v.{name}"));
        let first_step = start.tensors[&format!("adam.v.{name}")].1.iter().all(|&x| x == 0.0);
        let want = fx.values(&format!("grad.{name}"));
        if name == output_bias {
            // A sum of m·r³ terms of both signs: its error relative to Σ|terms| (see the
            // module documentation); the plain relative error is reported beside it.
            let cond = fx.scalar("output_bias_condition");
            let plain = rel_err(&grad, want);
            report.rows.push(("gradient, output bias / Σ|terms|", name.clone(), plain / cond));
            report.info.push(format!("output bias gradient, plain relative error {plain:.2e}"));
            if first_step {
                // v = (1 − β₂)g²: twice the gradient's relative error, held to the same measure.
                let plain_v = rel_err(&v, want_v);
                report.rows.push((
                    "adam second moment, output bias / 2Σ|terms|",
                    name,
                    plain_v / (2.0 * cond),
                ));
                report
                    .info
                    .push(format!("output bias second moment, plain relative error {plain_v:.2e}"));
                continue;
            }
            report.add("adam second moment", &name, &v, want_v);
            continue;
        }
        report.add("adam second moment", &name, &v, want_v);
        report.add("gradient", &name, &grad, want);
    }
    let samples = t.generator.forward(&fx.tensor("input.eval_z"), Mode::Eval).unwrap();
    report.add("eval-mode sample", "G(eval_z)", &flat(&samples), fx.values("eval.samples"));
    let logits = t.discriminator.forward(&fx.tensor("input.real"), Mode::Eval, true).unwrap();
    report.add("eval-mode D logit", "D(real)", &flat(&logits), fx.values("eval.d_logits"));
}

fn compare_log(row: &LogRow, fx: &Expected, report: &mut Report) {
    assert_eq!(row.d_updated, fx.meta["scalars"]["d_updated"].as_bool().unwrap());
    report.scalar("loss", "loss_d", row.loss_d, fx.scalar("loss_d"));
    report.scalar("loss", "loss_g", row.loss_g, fx.scalar("loss_g"));
    report.scalar("mean D output", "d_real", row.d_real, fx.scalar("d_real"));
    report.scalar("mean D output", "d_fake", row.d_fake, fx.scalar("d_fake"));
}

fn train_case(case: &str, checkpoint: &[u8], expected: &[u8]) {
    let (ck, fx) = load(case, checkpoint, expected);
    assert_eq!(fx.meta["kind"], "train");
    let config = fx.config();
    let mut t = Trainer::from_checkpoint(&ck, 0, &config, Device::Cpu).unwrap();
    let row = t.train_step_on(&fx.tensor("input.z"), &fx.tensor("input.real"), &config).unwrap();
    let mut report = Report::default();
    compare_log(&row, &fx, &mut report);
    compare_state(&mut t, &ck, &fx, &mut report);
    report.check(case);
}

/// 16³, two layers a side, batch norm after D's first convolution, minibatch discrimination
/// with B = 3, C = 2; the specification's initialization and Adam's first step; batch 4.
#[test]
fn train_iteration_matches_pytorch_16() {
    train_case(
        "train_a",
        include_bytes!("fixtures/torch_step/train_a.checkpoint.safetensors"),
        include_bytes!("fixtures/torch_step/train_a.expected.safetensors"),
    );
}

/// 8³, one layer a side, a bias instead of batch norm after D's first convolution, minibatch
/// discrimination with B = 5, C = 3; a perturbed initialization, the specification's learning
/// rates; batch 3.
#[test]
fn train_iteration_matches_pytorch_8_without_first_batch_norm() {
    train_case(
        "train_b",
        include_bytes!("fixtures/torch_step/train_b.checkpoint.safetensors"),
        include_bytes!("fixtures/torch_step/train_b.expected.safetensors"),
    );
}

/// One `pg_finetune` iteration (paper weights, minimize, D every iteration) from a checkpoint
/// three PyTorch iterations into training (non-zero Adam moments, steps 3), minibatch
/// discrimination with B = 4, C = 3, batch 5. The quality of object i is a given offset plus
/// its mean density, offsets spread so that the weights clip at both 0 and 2.
#[test]
fn finetune_iteration_matches_pytorch() {
    let (ck, fx) = load(
        "pg",
        include_bytes!("fixtures/torch_step/pg.checkpoint.safetensors"),
        include_bytes!("fixtures/torch_step/pg.expected.safetensors"),
    );
    assert_eq!(fx.meta["kind"], "pg");
    let config = fx.config();
    let offset = fx.values("input.quality_offset").to_vec();
    let quality = |s: Scored, v: &[f32]| {
        offset[s.index] + v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64
    };
    let mut t = Trainer::from_checkpoint(&ck, 0, &config, Device::Cpu).unwrap();
    let opts = PgOptions::default();
    let mut state = PgState::default();
    let (z, real) = (fx.tensor("input.z"), fx.tensor("input.real"));
    let row = t.pg_step_on(&z, &real, &config, &opts, &mut state, &quality).unwrap();
    let mut report = Report::default();
    compare_log(&row, &fx, &mut report);
    for (key, got) in [
        ("quality_mean", row.quality_mean),
        ("quality_std", row.quality_std),
        ("quality_d_corr", row.quality_d_corr),
        ("effective_batch", row.effective_batch),
        ("weight_mean", row.weight_mean),
    ] {
        report.scalar("finetune statistic", key, got.unwrap(), fx.scalar(key));
    }
    // The fixture's weights clip at both ends, so the clipping is exercised.
    let w: Vec<f64> = fx.meta["scalars"]["weights"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(w.contains(&0.0) && w.contains(&2.0), "{w:?}");
    compare_state(&mut t, &ck, &fx, &mut report);
    report.check("pg");
}
