//! `compare` against fixture numbers from SciPy and an independent implementation of the
//! bootstrap (`tools/compare_fixtures.py` wrote `stages/tests/fixtures/compare.json`).

use std::collections::BTreeMap;
use std::sync::Arc;

use arrow::array::{Array, BooleanArray, Float64Array, StringArray, UInt32Array};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use engine::artifact::gather_tables;
use engine::{Artifact, Context, StageKind};
use serde_json::{json, Value};

use super::stats::*;
use super::*;

fn fixture() -> Value {
    serde_json::from_str(include_str!("../../tests/fixtures/compare.json")).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

fn close(got: f64, want: f64, rel: f64, what: &str) {
    let tol = rel * want.abs().max(1e-300);
    assert!((got - want).abs() <= tol, "{what}: {got} vs {want} (rel {rel})");
}

#[test]
fn welch_matches_scipy() {
    for case in fixture()["welch"].as_array().unwrap() {
        let w = welch(&floats(&case["a"]), &floats(&case["b"])).unwrap();
        close(w.t, case["t"].as_f64().unwrap(), 1e-10, "t");
        close(w.df, case["df"].as_f64().unwrap(), 1e-10, "df");
        close(w.p, case["p"].as_f64().unwrap(), 1e-8, "p");
    }
    assert!(welch(&[1.0], &[1.0, 2.0]).is_none());
    assert!(welch(&[1.0, 1.0], &[2.0, 2.0]).is_none());
}

#[test]
fn student_quantiles_match_scipy() {
    for case in fixture()["t_ppf"].as_array().unwrap() {
        let x = student_quantile(case["q"].as_f64().unwrap(), case["df"].as_f64().unwrap());
        close(x, case["x"].as_f64().unwrap(), 1e-8, "t.ppf");
    }
}

#[test]
fn mann_whitney_matches_scipy_auto_method() {
    let cases = fixture()["mann_whitney"].as_array().unwrap().clone();
    let exact: Vec<bool> = cases
        .iter()
        .map(|c| mann_whitney(&floats(&c["a"]), &floats(&c["b"])).unwrap().exact)
        .collect();
    assert_eq!(exact, [true, true, false, false, false], "the method scipy's 'auto' picks");
    for case in &cases {
        let m = mann_whitney(&floats(&case["a"]), &floats(&case["b"])).unwrap();
        close(m.u, case["u"].as_f64().unwrap(), 1e-12, "U");
        close(m.p, case["p"].as_f64().unwrap(), 1e-9, "p");
    }
}

#[test]
fn exact_mann_whitney_agrees_with_counting_arrangements() {
    // Samples of 2 and 3 without ties: C(5, 2) = 10 equally likely rank sets for the first.
    // U of {1, 2} against {3, 4, 5} is 0; the two-sided p doubles P(U ≥ 6) = 1/10.
    let m = mann_whitney(&[1.0, 2.0], &[3.0, 4.0, 5.0]).unwrap();
    assert_eq!(m.u, 0.0);
    assert!((m.p - 0.2).abs() < 1e-15, "{}", m.p);
}

#[test]
fn sign_test_matches_scipy() {
    for case in fixture()["sign_test"].as_array().unwrap() {
        let p =
            sign_test(case["k"].as_u64().unwrap() as usize, case["n"].as_u64().unwrap() as usize);
        close(p, case["p"].as_f64().unwrap(), 1e-12, "sign test");
    }
}

#[test]
fn bootstrap_matches_an_independent_implementation() {
    for case in fixture()["bootstrap"].as_array().unwrap() {
        let values = floats(&case["values"]);
        let seed = case["seed"].as_u64().unwrap();
        let first: Vec<usize> =
            (0..values.len()).map(|i| bootstrap_index(seed, 0, i, values.len())).collect();
        let want: Vec<usize> = case["first_indices"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect();
        assert_eq!(first, want);
        let (lo, hi) = bootstrap_interval(
            &values,
            case["resamples"].as_u64().unwrap() as usize,
            seed,
            case["level"].as_f64().unwrap(),
        );
        close(lo, case["low"].as_f64().unwrap(), 1e-12, "low");
        close(hi, case["high"].as_f64().unwrap(), 1e-12, "high");
    }
}

#[test]
fn quantiles_interpolate_like_numpy() {
    let v = [1.0, 2.0, 4.0, 8.0];
    assert_eq!(quantile(&v, 0.0), 1.0);
    assert_eq!(quantile(&v, 1.0), 8.0);
    assert_eq!(quantile(&v, 0.5), 3.0);
    assert!((quantile(&v, 0.25) - 1.75).abs() < 1e-15);
}

fn scores(values: &[f64]) -> RecordBatch {
    let schema = Schema::new(vec![
        Field::new("id", DataType::UInt32, false),
        Field::new("score", DataType::Float64, false),
    ]);
    RecordBatch::try_new(
        Arc::new(schema),
        vec![
            Arc::new(UInt32Array::from_iter_values(0..values.len() as u32)),
            Arc::new(Float64Array::from(values.to_vec())),
        ],
    )
    .unwrap()
}

/// Gathered scores, one member per entry of `by`.
fn gathered(by: &[(BTreeMap<String, Value>, Vec<f64>)]) -> RecordBatch {
    let tables: Vec<(BTreeMap<String, Value>, RecordBatch)> =
        by.iter().map(|(t, v)| (t.clone(), scores(v))).collect();
    let refs: Vec<_> = tables.iter().map(|(t, b)| (t, b)).collect();
    gather_tables(&refs).unwrap()
}

fn seeds(v: &Value) -> Vec<(BTreeMap<String, Value>, Vec<f64>)> {
    ["1", "2", "3"]
        .iter()
        .map(|s| {
            (
                BTreeMap::from([("seed".to_string(), json!(s.parse::<i64>().unwrap()))]),
                floats(&v[*s]),
            )
        })
        .collect()
}

fn run(
    params: CompareParams,
    treatment: RecordBatch,
    control: RecordBatch,
    seed: u64,
) -> Result<Outputs, StageError> {
    let ctx = Context::for_test(
        [
            ("treatment".to_string(), Artifact::Table(treatment)),
            ("control".to_string(), Artifact::Table(control)),
        ],
        seed,
    );
    Compare::run(&params, &ctx)
}

fn column<'a>(t: &'a RecordBatch, name: &str) -> &'a Float64Array {
    t.column_by_name(name).unwrap().as_any().downcast_ref::<Float64Array>().unwrap()
}

#[test]
fn the_table_matches_scipy_per_replicate_and_pooled() {
    let f = fixture();
    let c = &f["comparison"];
    let params =
        CompareParams { bootstrap: c["bootstrap"].as_u64().unwrap() as u32, ..Default::default() };
    let out = run(
        params,
        gathered(&seeds(&c["treatment"])),
        gathered(&seeds(&c["control"])),
        c["seed"].as_u64().unwrap(),
    )
    .unwrap();
    let Artifact::Table(t) = &out["table"] else { panic!("table") };
    assert_eq!(t.num_rows(), 4);
    let rows = t.column_by_name("row").unwrap().as_any().downcast_ref::<StringArray>().unwrap();
    assert_eq!(
        rows.iter().flatten().collect::<Vec<_>>(),
        ["replicate", "replicate", "replicate", "pooled"]
    );
    let seed = t
        .column_by_name("seed")
        .unwrap()
        .as_any()
        .downcast_ref::<arrow::array::Int64Array>()
        .unwrap();
    assert_eq!(seed.iter().collect::<Vec<_>>(), [Some(1), Some(2), Some(3), None]);
    for (i, want) in c["rows"].as_array().unwrap().iter().enumerate() {
        for name in [
            "mean_treatment",
            "mean_control",
            "std_treatment",
            "std_control",
            "shift_std",
            "shift_low",
            "shift_high",
            "welch_t",
            "welch_df",
            "welch_p",
            "mannwhitney_u",
            "mannwhitney_p",
        ] {
            close(column(t, name).value(i), want[name].as_f64().unwrap(), 1e-9, name);
        }
    }
    let pooled = &c["pooled"];
    for name in ["shift_std", "shift_low", "shift_high", "sign_test_p"] {
        close(column(t, name).value(3), pooled[name].as_f64().unwrap(), 1e-12, name);
    }
    assert!(column(t, "welch_p").is_null(3));
    let favors = t
        .column_by_name("favors_treatment")
        .unwrap()
        .as_any()
        .downcast_ref::<BooleanArray>()
        .unwrap();
    let shifts: Vec<f64> = (0..4).map(|i| column(t, "shift_std").value(i)).collect();
    for (i, s) in shifts.iter().enumerate() {
        assert_eq!(favors.value(i), *s < 0.0, "minimize: lower is favored");
    }
    // Figures decode.
    let Artifact::File(png) = &out["figure"] else { panic!("figure") };
    assert_eq!(&png[1..4], b"PNG");
    let Artifact::File(svg) = &out["svg"] else { panic!("svg") };
    assert!(String::from_utf8(svg.clone()).unwrap().contains("pooled, 3 replicates"));
}

#[test]
fn maximize_flips_the_direction_and_the_seed_changes_only_the_interval() {
    let f = fixture();
    let c = &f["comparison"];
    let t = gathered(&seeds(&c["treatment"]));
    let k = gathered(&seeds(&c["control"]));
    let table = |p: CompareParams, seed| match &run(p, t.clone(), k.clone(), seed).unwrap()["table"]
    {
        Artifact::Table(t) => t.clone(),
        _ => panic!(),
    };
    let min = table(CompareParams::default(), 1);
    let max = table(CompareParams { objective: Objective::Maximize, ..Default::default() }, 1);
    let fav = |t: &RecordBatch| {
        t.column_by_name("favors_treatment")
            .unwrap()
            .as_any()
            .downcast_ref::<BooleanArray>()
            .unwrap()
            .iter()
            .collect::<Vec<_>>()
    };
    let flipped: Vec<Option<bool>> = fav(&min).iter().map(|b| b.map(|b| !b)).collect();
    assert_eq!(fav(&max), flipped);
    // With three replicates the 95% percentile interval is [min, max] whatever the seed (each
    // extreme resample has probability 1/27 > 2.5%); with six the seed moves it.
    let lowest = column(&min, "shift_std").iter().take(3).flatten().fold(f64::INFINITY, f64::min);
    assert!((column(&min, "shift_low").value(3) - lowest).abs() < 1e-12);
    let six: Vec<(BTreeMap<String, Value>, Vec<f64>)> = (1..=6)
        .map(|s| {
            (
                BTreeMap::from([("seed".to_string(), json!(s))]),
                (0..15).map(|i| ((i * s) as f64 * 0.7).sin()).collect(),
            )
        })
        .collect();
    let six_control: Vec<(BTreeMap<String, Value>, Vec<f64>)> = (1..=6)
        .map(|s| {
            (
                BTreeMap::from([("seed".to_string(), json!(s))]),
                (0..15).map(|i| ((i + s) as f64 * 0.3).cos()).collect(),
            )
        })
        .collect();
    let pooled =
        |seed| match &run(CompareParams::default(), gathered(&six), gathered(&six_control), seed)
            .unwrap()["table"]
        {
            Artifact::Table(t) => {
                (column(t, "shift_std").value(6), column(t, "shift_low").value(6))
            }
            _ => panic!(),
        };
    let (a, b) = (pooled(1), pooled(2));
    assert_eq!(a.0, b.0, "the pooled shift does not depend on the seed");
    assert_ne!(a.1, b.1, "the bootstrap interval does");
    // Deterministic in the seed.
    assert_eq!(min, table(CompareParams::default(), 1));
}

#[test]
fn extra_treatment_axes_form_groups_with_their_own_pooled_rows() {
    let mut t = Vec::new();
    let mut k = Vec::new();
    for seed in 1..=3i64 {
        for (w, d) in [("paper", -0.2), ("shuffled", 0.0)] {
            let tags = BTreeMap::from([
                ("seed".to_string(), json!(seed)),
                ("weights".to_string(), json!(w)),
            ]);
            t.push((tags, (0..20).map(|i| (i as f64 * 0.37 + seed as f64).sin() + d).collect()));
        }
        let tags = BTreeMap::from([("seed".to_string(), json!(seed))]);
        k.push((tags, (0..20).map(|i| (i as f64 * 0.53 + seed as f64).cos()).collect()));
    }
    let out =
        run(CompareParams { bootstrap: 200, ..Default::default() }, gathered(&t), gathered(&k), 5)
            .unwrap();
    let Artifact::Table(table) = &out["table"] else { panic!() };
    assert_eq!(table.num_rows(), 8, "3 replicates + pooled, per group");
    let w =
        table.column_by_name("weights").unwrap().as_any().downcast_ref::<StringArray>().unwrap();
    let rows = table.column_by_name("row").unwrap().as_any().downcast_ref::<StringArray>().unwrap();
    let pooled: Vec<&str> =
        (0..8).filter(|&i| rows.value(i) == "pooled").map(|i| w.value(i)).collect();
    assert_eq!(pooled, ["paper", "shuffled"]);
    // Each paper replicate is its shuffled one shifted by −0.2 in the data.
    let shift = column(table, "shift_std");
    let std = column(table, "std_control");
    let paper: Vec<usize> =
        (0..8).filter(|&i| rows.value(i) == "replicate" && w.value(i) == "paper").collect();
    let shuffled: Vec<usize> =
        (0..8).filter(|&i| rows.value(i) == "replicate" && w.value(i) == "shuffled").collect();
    for (&p, &s) in paper.iter().zip(&shuffled) {
        assert!((shift.value(p) - shift.value(s) + 0.2 / std.value(p)).abs() < 1e-12);
    }
}

#[test]
fn unpaired_or_disagreeing_axes_are_errors_that_name_them() {
    let t = gathered(&[
        (BTreeMap::from([("seed".to_string(), json!(1))]), vec![1.0, 2.0, 3.0]),
        (BTreeMap::from([("seed".to_string(), json!(2))]), vec![1.0, 2.0, 3.0]),
    ]);
    let k = gathered(&[(BTreeMap::from([("seed".to_string(), json!(1))]), vec![1.0, 2.5, 3.0])]);
    let e = run(CompareParams::default(), t.clone(), k, 0).unwrap_err().to_string();
    assert!(e.contains("no replicate control[seed=2]"), "{e}");
    let k = gathered(&[(BTreeMap::from([("other".to_string(), json!(1))]), vec![1.0, 2.5, 3.0])]);
    let e = run(CompareParams::default(), t, k, 0).unwrap_err().to_string();
    assert!(e.contains("axis `other` is not an axis of the treatment"), "{e}");
}

#[test]
fn plain_tables_are_one_replicate() {
    let out = run(
        CompareParams { bootstrap: 100, ..Default::default() },
        scores(&[1.0, 2.0, 3.0, 4.0]),
        scores(&[2.0, 3.0, 4.0, 5.0, 6.0]),
        0,
    )
    .unwrap();
    let Artifact::Table(t) = &out["table"] else { panic!() };
    assert_eq!(t.num_rows(), 2);
    let shift = column(t, "shift_std");
    let want = (2.5 - 4.0) / (2.5f64).sqrt();
    assert!((shift.value(0) - want).abs() < 1e-12);
    assert_eq!(shift.value(1), shift.value(0), "one replicate pools to itself");
}
