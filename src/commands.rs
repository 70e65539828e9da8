//! The subcommands that work on a pipeline file: `run`, `status`, `check`, `dag`, `export`,
//! `verify`, `gc`.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context as _, Result};
use cache::Cache;
use engine::diag::{did_you_mean, suggest};
use engine::{Event, Override, Plan, Registry, RunOptions};
use serde_json::json;

use crate::cli::{CacheArgs, Command, DagFormat};
use crate::output::{Progress, Stdout};
use crate::{exit, kinds, Usage};

pub fn dispatch(command: Command) -> Result<u8> {
    let registry = stages::registry();
    match command {
        Command::Run { file, set, only, force, jobs, dry_run, save_every, json, quiet, cache } => {
            let save_every = Duration::from_secs(save_every);
            run(
                &registry, &file, &set.set, &only, &force, jobs, dry_run, save_every, json, quiet,
                &cache,
            )
        }
        Command::Status { file, set, json, cache } => {
            status(&registry, &file, &set.set, json, &cache)
        }
        Command::Check { file, set } => {
            let plan = load(&registry, &file, &set.set)?;
            Stdout::default().line(&format!("{}: ok ({} stages)", plan.origin, plan.stages.len()));
            Ok(exit::OK)
        }
        Command::Dag { file, format } => {
            let plan = load(&registry, &file, &[])?;
            Stdout::default().line(&dag(&plan, format));
            Ok(exit::OK)
        }
        Command::Export { file, artifact, output, mesh_format, set, cache } => {
            export(&registry, &file, &artifact, &output, mesh_format.as_deref(), &set.set, &cache)
        }
        Command::Stages { kind, json } => kinds::list(&registry, kind.as_deref(), json),
        Command::Exec { kind, inputs, set, seed, out } => {
            kinds::exec(&registry, &kind, &inputs, &set, seed, &out)
        }
        Command::Verify { json, cache } => verify(&cache, json),
        Command::Gc { files, dry_run, cache } => gc(&registry, &files, dry_run, &cache),
    }
}

/// Load, apply overrides and validate.
fn load<'r>(registry: &'r Registry, file: &Path, set: &[String]) -> Result<Plan<'r>> {
    let overrides = set
        .iter()
        .map(|s| Override::parse(s))
        .collect::<Result<Vec<_>, _>>()
        .map_err(Usage::from)?;
    let doc = engine::load_file(file).map_err(Usage::from)?;
    Ok(engine::plan(&doc, registry, &overrides).map_err(Usage::from)?)
}

fn cache_dir(args: &CacheArgs) -> PathBuf {
    args.cache_dir
        .clone()
        .or_else(|| {
            std::env::var_os("PIPELINE_CACHE_DIR").filter(|v| !v.is_empty()).map(PathBuf::from)
        })
        .unwrap_or_else(|| PathBuf::from(".pipeline"))
}

/// The cache if it exists (reading commands do not create one).
fn existing_cache(args: &CacheArgs) -> Result<Option<Cache>> {
    let dir = cache_dir(args);
    if !dir.exists() {
        return Ok(None);
    }
    Ok(Some(
        Cache::open(&dir).with_context(|| format!("cannot open the cache `{}`", dir.display()))?,
    ))
}

fn stage_set(plan: &Plan<'_>, names: &[String], flag: &str) -> Result<BTreeSet<usize>> {
    names
        .iter()
        .map(|n| {
            plan.index_of(n).ok_or_else(|| {
                Usage(format!(
                    "`{flag} {n}`: the pipeline has no stage `{n}`{}",
                    did_you_mean(suggest(n, plan.stages.iter().map(|s| s.name.as_str())))
                ))
                .into()
            })
        })
        .collect()
}

#[allow(clippy::too_many_arguments)]
fn run(
    registry: &Registry,
    file: &Path,
    set: &[String],
    only: &[String],
    force: &[String],
    jobs: Option<usize>,
    dry_run: bool,
    save_every: Duration,
    json: bool,
    quiet: bool,
    cache_args: &CacheArgs,
) -> Result<u8> {
    let plan = load(registry, file, set)?;
    let force = stage_set(&plan, force, "--force")?;
    let only = if only.is_empty() { None } else { Some(stage_set(&plan, only, "--only")?) };
    if jobs == Some(0) {
        return Err(Usage("`--jobs` must be at least 1".into()).into());
    }
    if dry_run {
        let cache = existing_cache(cache_args)?;
        let states =
            engine::assess(&plan, cache.as_ref(), &force).context("cannot read the cache")?;
        let selected = match &only {
            Some(o) => plan.with_ancestors(o),
            None => (0..plan.stages.len()).collect(),
        };
        print_status(&plan, &states, cache.as_ref(), Some(&selected), json);
        return Ok(exit::OK);
    }
    let dir = cache_dir(cache_args);
    let cache =
        Cache::open(&dir).with_context(|| format!("cannot open the cache `{}`", dir.display()))?;
    let options = RunOptions { jobs: jobs.unwrap_or(0), force, only, save_every: Some(save_every) };
    let mut out = Stdout::default();
    let mut progress = Progress::new(quiet);
    let report = engine::run(&plan, &cache, &options, &mut |e: &Event| {
        progress.event(e);
        if json {
            out.json(e);
        }
    })?;
    for (stage, chain) in &report.failures {
        let kind = plan.index_of(stage).map(|i| plan.stages[i].kind.kind()).unwrap_or("?");
        eprintln!("error: stage `{stage}` (kind `{kind}`) failed: {}", chain.join(": "));
    }
    for e in &report.output_errors {
        eprintln!("error: {e}");
    }
    Ok(if report.ok { exit::OK } else { exit::STAGE_FAILED })
}

fn print_status(
    plan: &Plan<'_>,
    states: &[engine::StageState],
    cache: Option<&Cache>,
    selected: Option<&BTreeSet<usize>>,
    json: bool,
) {
    let mut out = Stdout::default();
    // Whether an interrupted run of the stage's current key saved a state to resume from.
    let resumable = |s: &engine::StageState| {
        !s.fresh && s.key.zip(cache).is_some_and(|(key, cache)| cache.partial_path(&key).is_file())
    };
    let rows: Vec<(usize, &engine::StageState)> =
        states.iter().enumerate().filter(|(i, _)| selected.is_none_or(|s| s.contains(i))).collect();
    if json {
        let stages: Vec<_> = rows
            .iter()
            .map(|(i, s)| {
                json!({
                    "name": plan.stages[*i].name,
                    "fresh": s.fresh,
                    "reasons": s.reasons.iter().map(|r| r.to_string()).collect::<Vec<_>>(),
                    "resumable": resumable(s),
                })
            })
            .collect();
        out.json(&json!({ "stages": stages }));
        return;
    }
    for (i, s) in rows {
        let name = &plan.stages[i].name;
        if s.fresh {
            out.line(&format!("fresh  {name}"));
        } else {
            let mut reasons: Vec<String> = s.reasons.iter().map(|r| r.to_string()).collect();
            if resumable(s) {
                reasons.push("an interrupted run saved its state; the next run resumes it".into());
            }
            out.line(&format!("stale  {name}: {}", reasons.join("; ")));
        }
    }
}

fn status(
    registry: &Registry,
    file: &Path,
    set: &[String],
    json: bool,
    cache_args: &CacheArgs,
) -> Result<u8> {
    let plan = load(registry, file, set)?;
    let cache = existing_cache(cache_args)?;
    let states =
        engine::assess(&plan, cache.as_ref(), &BTreeSet::new()).context("cannot read the cache")?;
    print_status(&plan, &states, cache.as_ref(), None, json);
    Ok(exit::OK)
}

fn dag(plan: &Plan<'_>, format: DagFormat) -> String {
    let mut lines = Vec::new();
    let edges = || {
        plan.stages.iter().enumerate().flat_map(move |(i, s)| {
            s.inputs.iter().map(move |(port, src)| (src.stage, src.port.as_str(), i, port.as_str()))
        })
    };
    match format {
        DagFormat::Text => {
            for s in &plan.stages {
                lines.push(format!("{} ({})", s.name, s.kind.kind()));
                for (port, src) in &s.inputs {
                    lines.push(format!("  {port} ← {}.{}", plan.stages[src.stage].name, src.port));
                }
            }
        }
        DagFormat::Dot => {
            lines.push(format!("digraph \"{}\" {{", plan.name));
            lines.push("  rankdir=LR;".into());
            for s in &plan.stages {
                lines.push(format!(
                    "  \"{}\" [label=\"{}\\n({})\"];",
                    s.name,
                    s.name,
                    s.kind.kind()
                ));
            }
            for (from, from_port, to, port) in edges() {
                lines.push(format!(
                    "  \"{}\" -> \"{}\" [label=\"{from_port} → {port}\"];",
                    plan.stages[from].name, plan.stages[to].name
                ));
            }
            lines.push("}".into());
        }
        DagFormat::Mermaid => {
            lines.push("flowchart LR".into());
            for s in &plan.stages {
                lines.push(format!("  {}[\"{}<br/>({})\"]", s.name, s.name, s.kind.kind()));
            }
            for (from, from_port, to, port) in edges() {
                lines.push(format!(
                    "  {} -->|{from_port} → {port}| {}",
                    plan.stages[from].name, plan.stages[to].name
                ));
            }
        }
    }
    lines.join("\n")
}

fn export(
    registry: &Registry,
    file: &Path,
    artifact: &str,
    output: &Path,
    mesh_format: Option<&str>,
    set: &[String],
    cache_args: &CacheArgs,
) -> Result<u8> {
    let plan = load(registry, file, set)?;
    let Some((stage, port)) = artifact.split_once('.') else {
        return Err(Usage(format!("`{artifact}` must be written `stage.port`")).into());
    };
    let Some(i) = plan.index_of(stage) else {
        return Err(Usage(format!(
            "the pipeline has no stage `{stage}`{}",
            did_you_mean(suggest(stage, plan.stages.iter().map(|s| s.name.as_str())))
        ))
        .into());
    };
    let Some(ty) = plan.output_type(i, port) else {
        let names: Vec<&str> = plan.stages[i].kind.outputs().iter().map(|p| p.name).collect();
        return Err(Usage(format!(
            "stage `{stage}` has no output port `{port}`{}",
            did_you_mean(suggest(port, names))
        ))
        .into());
    };
    if let Some(f) = mesh_format.filter(|f| !stages::artifacts::meshes::is_export_format(f)) {
        return Err(Usage(format!("unknown --mesh-format `{f}`: expected obj, ply or stl")).into());
    }
    if mesh_format.is_some() && ty.name != "meshes" {
        return Err(Usage(format!(
            "--mesh-format writes meshes, but `{artifact}` is a `{}` artifact",
            ty.name
        ))
        .into());
    }
    let cache = existing_cache(cache_args)?;
    let states =
        engine::assess(&plan, cache.as_ref(), &BTreeSet::new()).context("cannot read the cache")?;
    let (Some(cache), Some(outputs)) = (cache, states[i].outputs.as_ref()) else {
        return Err(Usage(format!("stage `{stage}` has no cached result for its current parameters and inputs; run the pipeline first")).into());
    };
    let Some(digest) = outputs.get(port).copied() else {
        return Err(Usage(format!(
            "the cached result of stage `{stage}` has no output `{port}`; run the pipeline again"
        ))
        .into());
    };
    let bytes = cache.get_object(&digest).with_context(|| {
        format!("cannot read `{artifact}`; run the pipeline again to recompute it")
    })?;
    if let Some(format) = mesh_format {
        let (batch, _) = engine::artifact::parquet_to_table(bytes)
            .with_context(|| format!("cannot read `{artifact}` as a table"))?;
        let written = stages::artifacts::meshes::export_files(&batch, output, format)
            .map_err(|e| anyhow::anyhow!("cannot export `{artifact}`: {e}"))?;
        eprintln!("wrote {} meshes into {}", written.len(), output.display());
        return Ok(exit::OK);
    }
    engine::exec::write_output(&bytes, &ty, output)
        .map_err(|e| anyhow::anyhow!("cannot write `{}`: {e}", output.display()))?;
    Ok(exit::OK)
}

fn verify(cache_args: &CacheArgs, json: bool) -> Result<u8> {
    let dir = cache_dir(cache_args);
    let Some(cache) = existing_cache(cache_args)? else {
        return Err(Usage(format!("there is no cache at `{}`", dir.display())).into());
    };
    let report = cache.verify().context("cannot verify the cache")?;
    let mut out = Stdout::default();
    if json {
        out.json(&json!({ "clean": report.is_clean(), "report": report }));
    } else {
        out.line(&format!(
            "{} objects ({} bytes), {} entries, {} partial states",
            report.objects,
            report.bytes,
            report.entries,
            report.partials + report.damaged_partials.len()
        ));
        for c in &report.corrupt {
            out.line(&format!(
                "corrupt object {} at `{}` (removed; the next run recomputes it)",
                c.digest,
                c.path.display()
            ));
        }
        for p in &report.unparsable {
            out.line(&format!("damaged entry `{}`", p.display()));
        }
        for p in &report.damaged_partials {
            out.line(&format!(
                "damaged partial state `{}` (the next run of its key ignores it and starts over)",
                p.display()
            ));
        }
        for m in &report.missing {
            out.line(&format!("entry {} names missing output `{}` = {}", m.key, m.port, m.digest));
        }
        for p in &report.stray {
            out.line(&format!("stray file `{}`", p.display()));
        }
        out.line(if report.is_clean() { "clean" } else { "problems found" });
    }
    Ok(if report.is_clean() { exit::OK } else { exit::STAGE_FAILED })
}

fn gc(registry: &Registry, files: &[PathBuf], dry_run: bool, cache_args: &CacheArgs) -> Result<u8> {
    let plans = files.iter().map(|f| load(registry, f, &[])).collect::<Result<Vec<_>>>()?;
    let dir = cache_dir(cache_args);
    let Some(cache) = existing_cache(cache_args)? else {
        return Err(Usage(format!("there is no cache at `{}`", dir.display())).into());
    };
    let mut keep = BTreeSet::new();
    for plan in &plans {
        let states = engine::assess(plan, Some(&cache), &BTreeSet::new())
            .context("cannot read the cache")?;
        for (i, s) in states.iter().enumerate() {
            // A stale stage's key keeps what an interrupted run of it saved to resume from.
            if let Some(key) = s.key {
                keep.insert(key);
            }
            if let Some(last) = cache.get_ref(&engine::fresh::ref_name(plan, i))? {
                keep.insert(last);
            }
        }
    }
    let report = cache.gc(&keep, dry_run).context("cannot collect garbage")?;
    let verb = if dry_run { "would remove" } else { "removed" };
    Stdout::default().line(&format!(
        "{verb} {} entries, {} objects and {} partial states ({} bytes); kept {} entries and {} objects",
        report.entries_removed,
        report.objects_removed,
        report.partials_removed,
        report.bytes_freed,
        report.entries_kept,
        report.objects_kept
    ));
    Ok(exit::OK)
}
