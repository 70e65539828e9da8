//! `pipeline report`: one self-contained HTML file about a pipeline's current state in the
//! cache, for a person to read or send: the DAG colored by state, and per stage its kind,
//! state and why, key, wall time, parameters (those differing from the kind's defaults
//! marked), inputs and outputs with digests and sizes, every figure inline, every table
//! summarized, training logs drawn as curves (by `stages::training_curves`, the code of the
//! stage kind of that name).
//!
//! The module gathers a [`Report`] here (reading the cache only through `Cache`'s methods and
//! the engine's `assess`), then [`html`] writes it; [`dag`] lays out the graph and [`table`]
//! summarizes tables. Nothing in the report depends on the time it was made, so the same cache
//! gives the same file. A pipeline never run, a damaged entry or an unreadable object gives a
//! report that says so at the stage concerned.

mod dag;
mod html;
mod table;

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use anyhow::{Context as _, Result};
use cache::{Cache, CacheError, Digest};
use engine::plan::show_input_name;
use engine::{failure, Artifact, ArtifactType, Form, Plan, Registry, StageState};
use serde_json::Value;
use stages::figure::Drawing;
use stages::training_curves::{Figure, Log, TrainingCurvesParams};

use crate::cli::CacheArgs;
use crate::commands::{cache_dir, existing_cache, load, reasons};
use crate::exit;

pub use table::TableSummary;

/// The state a stage is shown in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum State {
    Fresh,
    Stale,
    NeverRun,
    Failed,
}

impl State {
    pub fn label(self) -> &'static str {
        match self {
            State::Fresh => "fresh",
            State::Stale => "stale",
            State::NeverRun => "never run",
            State::Failed => "failed",
        }
    }

    /// The CSS class (and id part) of the state.
    pub fn class(self) -> &'static str {
        match self {
            State::Fresh => "fresh",
            State::Stale => "stale",
            State::NeverRun => "never",
            State::Failed => "failed",
        }
    }
}

/// Everything the report shows.
pub struct Report {
    pub pipeline: String,
    pub origin: String,
    /// The cache folder, and whether it exists.
    pub cache: (String, bool),
    pub stages: Vec<StageReport>,
    /// The stages in the order their sections appear, in groups (see [`groups`]).
    pub groups: Vec<Group>,
    /// Producer → consumer edges, by stage index.
    pub edges: Vec<(usize, usize)>,
}

/// Sections shown together under one heading.
pub struct Group {
    /// The stage as written, for the instances of an expanded stage; `None` for a stage shown
    /// on its own.
    pub title: Option<String>,
    pub stages: Vec<usize>,
}

/// One stage.
pub struct StageReport {
    /// The instance name (`stage@axis=value,…` for an instance of an expanded stage).
    pub name: String,
    /// Axis name → value label; empty for a stage that is not expanded.
    pub axes: BTreeMap<String, String>,
    pub kind: String,
    pub version: u32,
    pub doc: String,
    pub state: State,
    /// Why it is not fresh, as `pipeline status` says it.
    pub reasons: Vec<String>,
    /// The current key (known when every input is fresh).
    pub key: Option<Digest>,
    pub last_run: Option<LastRun>,
    pub params: Vec<Param>,
    pub inputs: Vec<Input>,
    pub outputs: Vec<Output>,
}

/// When and how long the stage last ran.
pub struct LastRun {
    pub seconds: f64,
    pub finished_unix: u64,
    /// Whether that run is the one of the current key (else of an earlier key).
    pub current: bool,
    /// Whether it failed.
    pub failed: bool,
}

/// One resolved parameter.
pub struct Param {
    /// Dotted inside `with`.
    pub path: String,
    pub value: String,
    /// The kind's default, when the kind has one for this path and it differs. (A parameter
    /// inside a variant other than the default's, such as `quality.grasp.friction` when the
    /// default quality is another kind, has none: only the variant's tag counts as changed.)
    pub default: Option<String>,
}

/// One connected input.
pub struct Input {
    pub port: String,
    /// `stage.port` it comes from.
    pub from: String,
    /// The producer's section.
    pub from_stage: String,
    /// Known when the producer is fresh.
    pub digest: Option<Digest>,
    pub size: Option<u64>,
}

/// One output port.
pub struct Output {
    pub port: String,
    pub ty: ArtifactType,
    pub digest: Option<Digest>,
    pub size: Option<u64>,
    pub content: Content,
}

/// What an output shows.
pub enum Content {
    /// The stage has no current result.
    NotComputed,
    /// A PNG image.
    Png(Vec<u8>),
    /// An SVG document (shown as an image).
    Svg(Vec<u8>),
    /// The same figure as the stage's PNG output `port`, not repeated.
    SameAs(String),
    Table(TableSummary),
    /// A training log: its table, and its curves as SVG (or why they cannot be drawn).
    Log(TableSummary, Result<Vec<u8>, String>, usize),
    /// A file shown by digest and size only.
    File,
    /// The object could not be read or decoded.
    Unreadable(String),
}

/// How many rows of a table the report shows.
pub const HEAD_ROWS: usize = 8;

/// `pipeline report FILE [--set …] -o OUTPUT`.
pub fn report(
    registry: &Registry,
    file: &Path,
    set: &[String],
    output: &Path,
    cache_args: &CacheArgs,
) -> Result<u8> {
    let plan = load(registry, file, set)?;
    let cache = existing_cache(cache_args)?;
    let report = gather(&plan, cache.as_ref(), &cache_dir(cache_args).display().to_string())?;
    let text = html::render(&report);
    engine::exec::write_atomic(output, text.as_bytes())
        .with_context(|| format!("cannot write `{}`", output.display()))?;
    let counts = [State::Fresh, State::Stale, State::NeverRun, State::Failed]
        .map(|s| (s, report.stages.iter().filter(|r| r.state == s).count()))
        .into_iter()
        .filter(|(_, n)| *n > 0)
        .map(|(s, n)| format!("{n} {}", s.label()))
        .collect::<Vec<_>>();
    eprintln!(
        "wrote {} ({} KiB): {} stages, {}",
        output.display(),
        text.len().div_ceil(1024),
        report.stages.len(),
        counts.join(", ")
    );
    Ok(exit::OK)
}

/// Gathers the report of `plan` against `cache` (`None`: there is no cache yet).
pub fn gather(plan: &Plan<'_>, cache: Option<&Cache>, cache_dir: &str) -> Result<Report> {
    let states = engine::assess(plan, cache.map(|c| c as &dyn cache::Store), &BTreeSet::new())
        .context("cannot read the cache")?;
    let mut stages = Vec::with_capacity(plan.stages.len());
    for (i, state) in states.iter().enumerate() {
        stages.push(stage_report(plan, &states, i, state, cache)?);
    }
    let edges = (0..plan.stages.len())
        .flat_map(|i| plan.dependencies(i).into_iter().map(move |d| (d, i)))
        .collect();
    Ok(Report {
        pipeline: plan.name.clone(),
        origin: plan.origin.clone(),
        cache: (cache_dir.to_string(), cache.is_some()),
        stages,
        groups: groups(plan),
        edges,
    })
}

/// The order of the sections: `compare` stages first (the result of a sweep), then every stage
/// in plan order, the instances of one expanded stage (`PlannedStage::instance_of`, which the
/// plan keeps together) in one group titled by the stage as written.
fn groups(plan: &Plan<'_>) -> Vec<Group> {
    let compare = |i: &usize| plan.stages[*i].kind.kind() == "compare";
    let (top, rest): (Vec<usize>, Vec<usize>) = (0..plan.stages.len()).partition(compare);
    let mut groups: Vec<Group> = Vec::new();
    for i in top.into_iter().chain(rest) {
        let stage = &plan.stages[i];
        if stage.axes.is_empty() {
            groups.push(Group { title: None, stages: vec![i] });
            continue;
        }
        match groups.last_mut() {
            Some(g) if g.title.as_deref() == Some(stage.instance_of.as_str()) => g.stages.push(i),
            _ => groups.push(Group { title: Some(stage.instance_of.clone()), stages: vec![i] }),
        }
    }
    groups
}

fn stage_report(
    plan: &Plan<'_>,
    states: &[StageState],
    i: usize,
    state: &StageState,
    cache: Option<&Cache>,
) -> Result<StageReport> {
    let stage = &plan.stages[i];
    let mut why = reasons(plan, i, state, cache)?;
    let failure = match (cache, &state.key) {
        (Some(c), Some(key)) if !state.fresh => failure::of_key(c, plan, i, key)?,
        _ => None,
    };
    if let (Some(c), Some(key), false) = (cache, &state.key, state.fresh) {
        if let Some(path) = c.damaged_entry(key)? {
            why.push(format!(
                "its cache entry `{}` is damaged (it does not parse); the next run recomputes it",
                path.display()
            ));
        }
    }
    let never = state.reasons.len() == 1 && state.reasons[0] == engine::Reason::NeverRun;
    let shown = if state.fresh {
        State::Fresh
    } else if failure.is_some() {
        State::Failed
    } else if never {
        State::NeverRun
    } else {
        State::Stale
    };
    let inputs = plan
        .input_slots(i)
        .into_iter()
        .map(|slot| {
            let src = slot.source;
            let digest = states[src.stage].outputs.as_ref().and_then(|o| o.get(&src.port)).copied();
            Input {
                port: show_input_name(&slot.key),
                from: format!("{}.{}", plan.stages[src.stage].name, src.port),
                from_stage: plan.stages[src.stage].name.clone(),
                digest,
                size: digest.and_then(|d| cache.and_then(|c| c.object_size(&d))),
            }
        })
        .collect();
    Ok(StageReport {
        name: stage.name.clone(),
        axes: stage.axes.clone(),
        kind: stage.kind.kind().to_string(),
        version: stage.kind.version(),
        doc: stage.kind.doc().to_string(),
        state: shown,
        reasons: why,
        key: state.key,
        last_run: match failure {
            Some(f) => Some(LastRun {
                seconds: f.seconds,
                finished_unix: f.finished_unix,
                current: true,
                failed: true,
            }),
            None => last_run(plan, i, state, cache)?,
        },
        params: params(&stage.params, &stage.kind.defaults()),
        inputs,
        outputs: outputs(plan, i, state, cache),
    })
}

/// The run behind the current result, or else the stage's last run under another key.
fn last_run(
    plan: &Plan<'_>,
    i: usize,
    state: &StageState,
    cache: Option<&Cache>,
) -> Result<Option<LastRun>, CacheError> {
    let Some(cache) = cache else { return Ok(None) };
    if let (true, Some(key)) = (state.fresh, state.key) {
        if let Some(e) = cache.get_entry(&key)? {
            return Ok(Some(LastRun {
                seconds: e.seconds,
                finished_unix: e.finished_unix,
                current: true,
                failed: false,
            }));
        }
    }
    let Some(last) = cache.get_ref(&engine::fresh::ref_name(plan, i))? else { return Ok(None) };
    Ok(cache.get_entry(&last)?.map(|e| LastRun {
        seconds: e.seconds,
        finished_unix: e.finished_unix,
        current: Some(last) == state.key,
        failed: false,
    }))
}

/// The resolved parameters, flattened to dotted paths, each with the default it differs from.
fn params(resolved: &Value, defaults: &Value) -> Vec<Param> {
    let mut flat = BTreeMap::new();
    flatten("", resolved, &mut flat);
    let mut flat_defaults = BTreeMap::new();
    flatten("", defaults, &mut flat_defaults);
    flat.into_iter()
        .map(|(path, value)| {
            let default = flat_defaults.get(&path).filter(|d| **d != value).map(show);
            Param { path, value: show(&value), default }
        })
        .collect()
}

fn flatten(prefix: &str, value: &Value, out: &mut BTreeMap<String, Value>) {
    match value {
        Value::Object(map) if !map.is_empty() => {
            for (k, v) in map {
                let path = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                flatten(&path, v, out);
            }
        }
        Value::Null if prefix.is_empty() => {}
        v => {
            out.insert(prefix.to_string(), v.clone());
        }
    }
}

/// A parameter value as written in a pipeline file: strings bare, and numbers that are `f32`
/// parameters widened to JSON's `f64` (0.4000000059604645) in their short `f32` form (0.4).
fn show(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Number(_) => number(v),
        Value::Array(items) => {
            format!("[{}]", items.iter().map(show_nested).collect::<Vec<_>>().join(", "))
        }
        v => v.to_string(),
    }
}

fn show_nested(v: &Value) -> String {
    match v {
        Value::String(_) => v.to_string(),
        v => show(v),
    }
}

fn number(v: &Value) -> String {
    match v.as_f64() {
        Some(x) if v.is_f64() && x.is_finite() && f64::from(x as f32) == x => {
            let short = format!("{}", x as f32);
            if short.len() < format!("{x}").len() {
                short
            } else {
                v.to_string()
            }
        }
        _ => v.to_string(),
    }
}

/// Every output port with what it shows.
fn outputs(plan: &Plan<'_>, i: usize, state: &StageState, cache: Option<&Cache>) -> Vec<Output> {
    let ports = plan.stages[i].kind.outputs();
    let png_port = ports.iter().find(|p| p.ty.name == "figure").map(|p| p.name);
    ports
        .iter()
        .map(|port| {
            let digest = state.outputs.as_ref().and_then(|o| o.get(port.name)).copied();
            let size = digest.and_then(|d| cache.and_then(|c| c.object_size(&d)));
            let content = match (digest, cache) {
                (Some(d), Some(c)) => match (port.ty.name, png_port) {
                    ("svg", Some(png)) => Content::SameAs(png.to_string()),
                    _ => content(c, &d, &port.ty, &plan.stages[i].name),
                },
                _ => Content::NotComputed,
            };
            Output { port: port.name.to_string(), ty: port.ty, digest, size, content }
        })
        .collect()
}

/// What the object `digest` (of type `ty`) shows.
fn content(cache: &Cache, digest: &Digest, ty: &ArtifactType, stage: &str) -> Content {
    let shows = matches!(ty.form, Form::Table) || matches!(ty.name, "figure" | "svg");
    if !shows {
        return Content::File;
    }
    let bytes = match cache.get_object(digest) {
        Ok(b) => b,
        Err(CacheError::Corrupt { .. }) => {
            return Content::Unreadable(
                "the stored object is corrupt (removed; the next run recomputes the stage)".into(),
            )
        }
        Err(CacheError::MissingObject { .. }) => {
            return Content::Unreadable("the stored object is missing".into())
        }
        Err(e) => return Content::Unreadable(error_text(&e)),
    };
    match ty.name {
        "figure" => return Content::Png(bytes),
        "svg" => return Content::Svg(bytes),
        _ => {}
    }
    let batch = match engine::artifact::decode(bytes, ty) {
        Ok(Artifact::Table(t)) => t,
        Ok(Artifact::File(_)) => return Content::File,
        Err(e) => return Content::Unreadable(error_text(&e)),
    };
    let summary = TableSummary::of(&batch, HEAD_ROWS);
    if ty.name == "log" {
        let window = curves_window(batch.num_rows());
        let curves = Log::from_table(stage, &batch)
            .and_then(|log| {
                let params =
                    TrainingCurvesParams { moving_average: window as u32, ..Default::default() };
                Figure::new(vec![log], &params)?.svg()
            })
            .map(String::into_bytes)
            .map_err(|e| error_text(&e));
        return Content::Log(summary, curves, window);
    }
    Content::Table(summary)
}

/// The moving-average window the report draws a log of `rows` iterations with: none for short
/// logs, about a thirtieth of the log otherwise.
fn curves_window(rows: usize) -> usize {
    if rows < 60 {
        0
    } else {
        rows / 30
    }
}

fn error_text(e: &(dyn std::error::Error + 'static)) -> String {
    engine::exec::error_chain(e).join(": ")
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;

    #[test]
    fn parameters_are_flattened_and_compared_with_the_defaults() {
        let resolved = json!({
            "iterations": 100,
            "lr": 0.0010000000474974513,
            "widths": [0.4000000059604645, 2.5],
            "quality": { "kind": "grasp", "grasp": { "friction": 0.5 } },
            "name": "x",
        });
        let defaults = json!({
            "iterations": 500,
            "lr": 0.0010000000474974513,
            "widths": [0.4000000059604645, 2.5],
            "quality": { "kind": "occupancy" },
            "name": "x",
        });
        let got: Vec<(String, String, Option<String>)> = params(&resolved, &defaults)
            .into_iter()
            .map(|p| (p.path, p.value, p.default))
            .collect();
        let row = |p: &str, v: &str, d: Option<&str>| {
            (p.to_string(), v.to_string(), d.map(str::to_string))
        };
        assert_eq!(
            got,
            [
                row("iterations", "100", Some("500")),
                row("lr", "0.001", None),
                row("name", "x", None),
                // Inside a variant the default does not have: not counted as changed.
                row("quality.grasp.friction", "0.5", None),
                row("quality.kind", "grasp", Some("occupancy")),
                row("widths", "[0.4, 2.5]", None),
            ]
        );
        // A true f64 keeps its digits.
        assert_eq!(show(&json!(0.1)), "0.1");
        assert_eq!(show(&json!(1e-5)), "0.00001");
        assert_eq!(show(&json!(["a", 1])), "[\"a\", 1]");
    }

    #[test]
    fn long_logs_are_drawn_with_a_moving_average() {
        assert_eq!(curves_window(2), 0);
        assert_eq!(curves_window(59), 0);
        assert_eq!(curves_window(100), 3);
        assert_eq!(curves_window(600), 20);
    }
}
