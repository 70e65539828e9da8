//! The loader and planner against a small registry of kinds defined here: fuzzed with
//! proptest (no input panics them), plus direct checks of plans and of a run on a real cache.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

use arrow::array::{Array, Float64Array};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use engine::{
    Artifact, ArtifactType, Context, Event, Form, Outputs, Override, ParamError, Port, Registry,
    RunOptions, StageError, StageKind, Status,
};
use proptest::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

const NUM: ArtifactType = ArtifactType { name: "num", form: Form::Table, version: 1 };

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
struct SourceParams {
    value: f64,
    count: u32,
    inner: Inner,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
struct Inner {
    depth: u8,
}

impl Default for SourceParams {
    fn default() -> Self {
        Self { value: 1.0, count: 2, inner: Inner::default() }
    }
}

fn table(v: Vec<f64>) -> Artifact {
    let schema = Schema::new(vec![Field::new("v", DataType::Float64, false)]);
    Artifact::Table(
        RecordBatch::try_new(Arc::new(schema), vec![Arc::new(Float64Array::from(v))]).unwrap(),
    )
}

struct Source;
impl StageKind for Source {
    type Params = SourceParams;
    const KIND: &'static str = "source";
    const VERSION: u32 = 1;
    const DOC: &'static str = "numbers";
    const INPUTS: &'static [Port] = &[];
    const OUTPUTS: &'static [Port] = &[Port::new("out", NUM, "numbers")];
    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        if p.count == 0 {
            return Err(ParamError::new("count", "must be at least 1"));
        }
        if p.inner.depth > 5 {
            return Err(ParamError::new("inner.depth", "must be at most 5"));
        }
        Ok(())
    }
    fn run(p: &Self::Params, _ctx: &Context) -> Result<Outputs, StageError> {
        Ok(BTreeMap::from([("out".to_string(), table(vec![p.value; p.count as usize]))]))
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
struct NoParams {}

struct Double;
impl StageKind for Double {
    type Params = NoParams;
    const KIND: &'static str = "double";
    const VERSION: u32 = 3;
    const DOC: &'static str = "times two";
    const INPUTS: &'static [Port] = &[Port::new("x", NUM, "numbers")];
    const OUTPUTS: &'static [Port] = &[Port::new("out", NUM, "numbers")];
    fn run(_p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let Artifact::Table(t) = ctx.get("x").ok_or(StageError::MissingInput("x".into()))? else {
            return Err(StageError::bad_input("x", "not a table"));
        };
        let v = t.column(0).as_any().downcast_ref::<Float64Array>().unwrap();
        Ok(BTreeMap::from([(
            "out".to_string(),
            table(v.values().iter().map(|x| x * 2.0).collect()),
        )]))
    }
}

fn registry() -> Registry {
    let mut r = Registry::default();
    r.register::<Source>().register::<Double>();
    r
}

const GOOD: &str = "name: p\nseed: 3\nstages:\n  a:\n    kind: source\n    with: { value: 2, inner: { depth: 1 } }\n  b:\n    kind: double\n    inputs: { x: a.out }\n";

fn plan_text(text: &str, sets: &[&str]) -> Result<usize, engine::Diagnostics> {
    let r = registry();
    let doc = engine::load_str("p.yaml", text)?;
    let overrides = sets.iter().map(|s| Override::parse(s)).collect::<Result<Vec<_>, _>>()?;
    Ok(engine::plan(&doc, &r, &overrides)?.stages.len())
}

#[test]
fn plans_a_good_pipeline_in_order() {
    let r = registry();
    let doc = engine::load_str("p.yaml", GOOD).unwrap();
    let plan = engine::plan(&doc, &r, &[]).unwrap();
    let names: Vec<&str> = plan.stages.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["a", "b"]);
    assert_eq!(
        plan.stages[0].params,
        serde_json::json!({"value": 2.0, "count": 2, "inner": {"depth": 1}})
    );
    assert_eq!(plan.stages[1].seed, 3);
    assert_eq!(plan.graph.edge_count(), 1);
}

#[test]
fn stages_follow_what_they_read_and_otherwise_the_file() {
    let r = registry();
    let names = |text: &str| -> Vec<String> {
        let doc = engine::load_str("p.yaml", text).unwrap();
        engine::plan(&doc, &r, &[]).unwrap().stages.iter().map(|s| s.name.clone()).collect()
    };
    let text = "name: p\nstages:\n  q: { kind: double, inputs: { x: s.out } }\n  p: { kind: source }\n  s: { kind: source }\n  r: { kind: double, inputs: { x: p.out } }\n  z: { kind: source }\n";
    assert_eq!(names(text), ["s", "q", "p", "r", "z"]);
    let text =
        "name: p\nstages:\n  z: { kind: source }\n  y: { kind: source }\n  x: { kind: source }\n";
    assert_eq!(names(text), ["z", "y", "x"]);
}

#[test]
fn a_job_travels_as_json_and_runs_the_same() {
    use engine::{Job, JobOutcome};
    let r = registry();
    let doc = engine::load_str("p.yaml", GOOD).unwrap();
    let plan = engine::plan(&doc, &r, &[]).unwrap();
    let job = Job::for_stage(&plan, 0, &BTreeMap::new(), false, None).unwrap();
    let text = serde_json::to_string(&job).unwrap();
    let back: Job = serde_json::from_str(&text).unwrap();
    assert_eq!(back, job);
    assert_eq!(back.key(), job.key());
    let dir = tempfile::tempdir().unwrap();
    let store: std::sync::Arc<dyn cache::Store> =
        std::sync::Arc::new(cache::Cache::open(dir.path()).unwrap());
    let env = engine::exec::JobEnv {
        progress: std::sync::Arc::new(engine::NoProgress),
        on_start: &|| {},
    };
    let ran = engine::execute(&back, plan.stages[0].kind, &store, &env);
    let JobOutcome::Done { status: Status::Ran, outputs, .. } = ran else { panic!("{ran:?}") };
    let again = engine::execute(&job, plan.stages[0].kind, &store, &env);
    let JobOutcome::Done { status: Status::Cached, outputs: cached, .. } = again else {
        panic!("{again:?}")
    };
    assert_eq!(outputs, cached);
    // A job for another kind version is refused, not run.
    let mut stale = job.clone();
    stale.key_document.kind_version += 1;
    let refused = engine::execute(&stale, plan.stages[0].kind, &store, &env);
    assert!(matches!(refused, JobOutcome::Failed { .. }), "{refused:?}");
}

#[test]
fn nested_range_errors_point_at_their_value() {
    let e = plan_text(GOOD, &[]).map(|_| ());
    assert!(e.is_ok());
    let e = plan_text(&GOOD.replace("depth: 1", "depth: 9"), &[]).unwrap_err();
    let d = &e.0[0];
    assert_eq!(d.message, "stage `a` (kind `source`): parameter `inner.depth`: must be at most 5");
    assert_eq!(d.span.map(|s| (s.line, s.col)), Some((6, 39)));
    let e = plan_text(GOOD, &["a.inner.depth=7"]).unwrap_err();
    assert_eq!(e.0[0].origin, "--set");
    assert!(e.0[0].message.starts_with("`--set a.inner.depth=7`: "), "{}", e.0[0].message);
}

#[test]
fn a_run_caches_and_cuts_off() {
    let dir = tempfile::tempdir().unwrap();
    let cache: std::sync::Arc<dyn cache::Store> =
        std::sync::Arc::new(cache::Cache::open(&dir.path().join("c")).unwrap());
    let r = registry();
    let run = |text: &str| {
        let doc = engine::load_str("p.yaml", text).unwrap();
        let plan = engine::plan(&doc, &r, &[]).unwrap();
        let mut events = Vec::new();
        let report = engine::run(
            &plan,
            &cache,
            &RunOptions { jobs: 2, ..Default::default() },
            &mut |e: &Event| events.push(e.clone()),
        )
        .unwrap();
        assert!(matches!(events.last(), Some(Event::Summary { ok: true, .. })));
        report.stages.iter().map(|s| (s.name.clone(), s.status)).collect::<BTreeMap<_, _>>()
    };
    assert_eq!(run(GOOD), BTreeMap::from([("a".into(), Status::Ran), ("b".into(), Status::Ran)]));
    assert_eq!(
        run(GOOD),
        BTreeMap::from([("a".into(), Status::Cached), ("b".into(), Status::Cached)])
    );
    // `inner.depth` changes a's key but not its bytes: b stays cached.
    let other = GOOD.replace("depth: 1", "depth: 2");
    assert_eq!(
        run(&other),
        BTreeMap::from([("a".into(), Status::Ran), ("b".into(), Status::Cached)])
    );
    let doc = engine::load_str("p.yaml", &other.replace("value: 2", "value: 3")).unwrap();
    let plan = engine::plan(&doc, &r, &[]).unwrap();
    let states = engine::assess(&plan, Some(cache.as_ref()), &BTreeSet::new()).unwrap();
    let reasons: Vec<String> = states[0].reasons.iter().map(|r| r.to_string()).collect();
    assert_eq!(reasons, ["with.value 2.0 → 3.0"]);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    /// Arbitrary text never panics the loader or the planner.
    #[test]
    fn arbitrary_text_does_not_panic(text in "\\PC{0,200}") {
        let _ = plan_text(&text, &[]);
    }

    /// YAML-ish text built from the pipeline's own vocabulary never panics either.
    #[test]
    fn yamlish_text_does_not_panic(parts in proptest::collection::vec(prop_oneof![
        Just("name: p\n"), Just("stages:\n"), Just("  a:\n"), Just("  b:\n"), Just("    kind: source\n"),
        Just("    kind: double\n"), Just("    inputs: { x: a.out }\n"), Just("    inputs: { x: b.out }\n"),
        Just("    with: { count: 0 }\n"), Just("    with: { inner: { depth: 300 } }\n"), Just("    with: [1, {\n"),
        Just("seed: -1\n"), Just("outputs: { a.out: x }\n"), Just("  &x a: *x\n"), Just("? [a]\n: b\n"),
        Just("    seed: 99999999999999999999\n"), Just("\t"), Just("---\n"), Just("'"), Just("{"), Just(":"),
    ], 0..14)) {
        let text: String = parts.concat();
        let _ = plan_text(&text, &[]);
    }

    /// Mutations of a valid pipeline (a byte replaced, removed or inserted) never panic.
    #[test]
    fn mutations_of_a_good_pipeline_do_not_panic(at in 0usize..GOOD.len(), byte in any::<u8>(), op in 0u8..3) {
        let mut bytes = GOOD.as_bytes().to_vec();
        match op {
            0 => bytes[at] = byte,
            1 => { bytes.remove(at); }
            _ => bytes.insert(at, byte),
        }
        let text = String::from_utf8_lossy(&bytes).into_owned();
        let _ = plan_text(&text, &[]);
    }

    /// Arbitrary overrides never panic.
    #[test]
    fn arbitrary_overrides_do_not_panic(set in "[a-z.]{0,12}=\\PC{0,12}") {
        let _ = plan_text(GOOD, &[set.as_str()]);
    }
}
