//! The subcommands that work on a pipeline file: `run`, `status`, `check`, `dag`, `export`,
//! `verify`, `gc`, `push`, `pull` (and `report`, in its own module).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context as _, Result};
use std::sync::Arc;

use cache::{Cache, Digest, Layered, Remote, Store};
use engine::diag::{did_you_mean, suggest};
use engine::{Event, Override, Plan, Registry, RunOptions};
use serde_json::json;

use crate::cli::{CacheArgs, Command, DagFormat, ExecutorKind};
use crate::output::{Progress, Stdout};
use crate::slurm::{Slurm, SlurmOptions};
use crate::{exit, kinds, Usage};

pub fn dispatch(command: Command) -> Result<u8> {
    let registry = stages::registry();
    match command {
        Command::Run {
            file,
            set,
            only,
            force,
            jobs,
            dry_run,
            save_every,
            json,
            quiet,
            executor,
            slurm_dir,
            cache,
        } => {
            let how = How {
                jobs,
                dry_run,
                save_every: Duration::from_secs(save_every),
                json,
                quiet,
                executor,
                slurm_dir,
            };
            run(&registry, &file, &set.set, &only, &force, &how, &cache)
        }
        Command::Worker { file, list } => {
            crate::worker::run(&registry, file.as_deref(), list.as_deref())
        }
        Command::Status { file, set, json, cache } => {
            status(&registry, &file, &set.set, json, &cache)
        }
        Command::Check { file, set } => {
            let plan = load(&registry, &file, &set.set)?;
            let bases: BTreeSet<&str> =
                plan.stages.iter().map(|s| s.instance_of.as_str()).collect();
            let line = if plan.has_instances() {
                format!(
                    "{}: ok ({} stages, {} instances)",
                    plan.origin,
                    bases.len(),
                    plan.stages.len()
                )
            } else {
                format!("{}: ok ({} stages)", plan.origin, plan.stages.len())
            };
            Stdout::default().line(&line);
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
        Command::Report { file, output, set, cache } => {
            crate::report::report(&registry, &file, &set.set, &output, &cache)
        }
        Command::Stages { kind, json } => kinds::list(&registry, kind.as_deref(), json),
        Command::Exec { kind, inputs, set, seed, out } => {
            kinds::exec(&registry, &kind, &inputs, &set, seed, &out)
        }
        Command::Verify { json, cache } => verify(&cache, json),
        Command::Gc { files, dry_run, grace, cache } => {
            gc(&registry, &files, dry_run, Duration::from_secs(grace), &cache)
        }
        Command::Push { files, set, cache } => push(&registry, &files, &set.set, &cache),
        Command::Pull { files, set, cache } => pull(&registry, &files, &set.set, &cache),
    }
}

/// Load, apply overrides and validate.
pub(crate) fn load<'r>(registry: &'r Registry, file: &Path, set: &[String]) -> Result<Plan<'r>> {
    let overrides = set
        .iter()
        .map(|s| Override::parse(s))
        .collect::<Result<Vec<_>, _>>()
        .map_err(Usage::from)?;
    let doc = engine::load_file(file).map_err(Usage::from)?;
    Ok(engine::plan(&doc, registry, &overrides).map_err(Usage::from)?)
}

pub(crate) fn cache_dir(args: &CacheArgs) -> PathBuf {
    args.cache_dir
        .clone()
        .or_else(|| {
            std::env::var_os("PIPELINE_CACHE_DIR").filter(|v| !v.is_empty()).map(PathBuf::from)
        })
        .unwrap_or_else(|| PathBuf::from(".pipeline"))
}

/// The cache if it exists (reading commands do not create one).
pub(crate) fn existing_cache(args: &CacheArgs) -> Result<Option<Cache>> {
    let dir = cache_dir(args);
    if !dir.exists() {
        return Ok(None);
    }
    Ok(Some(
        Cache::open(&dir).with_context(|| format!("cannot open the cache `{}`", dir.display()))?,
    ))
}

/// The remote cache's URL: `--remote`, else $PIPELINE_REMOTE.
fn remote_url(args: &CacheArgs) -> Option<String> {
    args.remote.clone().or_else(|| std::env::var("PIPELINE_REMOTE").ok()).filter(|u| !u.is_empty())
}

/// The remote cache, when one is given (nothing is sent yet).
fn open_remote(args: &CacheArgs) -> Result<Option<Remote>> {
    match remote_url(args) {
        None => Ok(None),
        Some(url) => Ok(Some(Remote::open(&url).map_err(|e| Usage(e.to_string()))?)),
    }
}

/// The cache folder (created if need be), with the remote behind it when one is given.
fn open_store(args: &CacheArgs) -> Result<(Cache, Arc<dyn Store>)> {
    let dir = cache_dir(args);
    let cache =
        Cache::open(&dir).with_context(|| format!("cannot open the cache `{}`", dir.display()))?;
    let store: Arc<dyn Store> = match open_remote(args)? {
        Some(remote) => Arc::new(Layered::new(cache.clone(), remote)),
        None => Arc::new(cache.clone()),
    };
    Ok((cache, store))
}

/// The store that reading commands use: the existing folder (none is created), or, with a
/// remote, the folder and the remote behind it (so that what is missing here is fetched).
fn reading_store(args: &CacheArgs) -> Result<Option<(Cache, Arc<dyn Store>)>> {
    if remote_url(args).is_some() {
        return open_store(args).map(Some);
    }
    Ok(existing_cache(args)?.map(|c| {
        let store: Arc<dyn Store> = Arc::new(c.clone());
        (c, store)
    }))
}

/// The cache as the engine sees it.
fn store_of(store: Option<&(Cache, Arc<dyn Store>)>) -> Option<&dyn Store> {
    store.map(|(_, s)| s.as_ref())
}

/// The instances that `--only`/`--force` selectors name (a stage name selects every instance).
fn stage_set(plan: &Plan<'_>, names: &[String], flag: &str) -> Result<BTreeSet<usize>> {
    let mut out = BTreeSet::new();
    for n in names {
        let found = plan.select(n).map_err(|e| Usage(format!("`{flag} {n}`: {e}")))?;
        out.extend(found);
    }
    Ok(out)
}

/// How `run` runs: the options beyond the pipeline and its selection.
struct How {
    jobs: Option<usize>,
    dry_run: bool,
    save_every: Duration,
    json: bool,
    quiet: bool,
    executor: ExecutorKind,
    slurm_dir: Option<PathBuf>,
}

fn run(
    registry: &Registry,
    file: &Path,
    set: &[String],
    only: &[String],
    force: &[String],
    how: &How,
    cache_args: &CacheArgs,
) -> Result<u8> {
    let How { jobs, dry_run, save_every, json, quiet, .. } = *how;
    if let Some(n) = jobs.filter(|&n| n > 0) {
        // Before anything hashes in parallel, so that the stages' pool has `--jobs` threads.
        engine::exec::init_pool(n);
    }
    let plan = load(registry, file, set)?;
    let force = stage_set(&plan, force, "--force")?;
    let only = if only.is_empty() { None } else { Some(stage_set(&plan, only, "--only")?) };
    if jobs == Some(0) {
        return Err(Usage("`--jobs` must be at least 1".into()).into());
    }
    if dry_run {
        let store = reading_store(cache_args)?;
        let states = engine::assess(&plan, store_of(store.as_ref()), &force)
            .context("cannot read the cache")?;
        let selected = match &only {
            Some(o) => plan.with_ancestors(o),
            None => (0..plan.stages.len()).collect(),
        };
        print_status(&plan, &states, store.as_ref().map(|(c, _)| c), Some(&selected), json)?;
        return Ok(exit::OK);
    }
    let dir = cache_dir(cache_args);
    let (_, store) = open_store(cache_args)?;
    let options = RunOptions { jobs: jobs.unwrap_or(0), force, only, save_every: Some(save_every) };
    let mut out = Stdout::default();
    let mut progress = Progress::new(quiet);
    let mut emit = |e: &Event| {
        progress.event(e);
        if json {
            out.json(e);
        }
    };
    let report = match how.executor {
        ExecutorKind::Local => engine::run(&plan, &store, &options, &mut emit)?,
        ExecutorKind::Slurm => {
            let cache_dir = std::path::absolute(&dir)
                .with_context(|| format!("cannot resolve `{}`", dir.display()))?;
            let slurm_dir = match &how.slurm_dir {
                Some(d) => std::path::absolute(d)
                    .with_context(|| format!("cannot resolve `{}`", d.display()))?,
                None => {
                    let name = cache_dir.file_name().unwrap_or_default().to_string_lossy();
                    cache_dir.with_file_name(format!("{name}-slurm"))
                }
            };
            let exe = std::env::current_exe().context("cannot find the pipeline binary")?;
            let remote = remote_url(cache_args);
            let options_slurm = SlurmOptions { dir: slurm_dir.clone(), cache_dir, exe, remote };
            let mut slurm = Slurm::new(&plan, &store, options_slurm)
                .with_context(|| format!("cannot create `{}`", slurm_dir.display()))?;
            crate::slurm::catch_interrupts();
            engine::exec::schedule::drive(&plan, store.as_ref(), &mut slurm, &options, &mut emit)?
        }
    };
    for (stage, chain) in &report.failures {
        let kind = plan.index_of(stage).map(|i| plan.stages[i].kind.kind()).unwrap_or("?");
        eprintln!("error: stage `{stage}` (kind `{kind}`) failed: {}", chain.join(": "));
    }
    for e in &report.output_errors {
        eprintln!("error: {e}");
    }
    Ok(if report.ok { exit::OK } else { exit::STAGE_FAILED })
}

/// Why a stage is not fresh, as `status` says it: the engine's reasons, then whether an
/// interrupted run saved a state to resume from and whether the current key's last run failed.
pub(crate) fn reasons(
    plan: &Plan<'_>,
    stage: usize,
    s: &engine::StageState,
    cache: Option<&Cache>,
) -> Result<Vec<String>> {
    let mut out: Vec<String> = s.reasons.iter().map(|r| r.to_string()).collect();
    let (Some(cache), Some(key), false) = (cache, s.key, s.fresh) else { return Ok(out) };
    if let Some(f) = engine::failure::of_key(cache, plan, stage, &key)? {
        out.push(format!("its last run failed: {}", f.error.join(": ")));
    }
    if cache.has_partial(&key) {
        out.push("an interrupted run saved its state; the next run resumes it".into());
    }
    Ok(out)
}

fn print_status(
    plan: &Plan<'_>,
    states: &[engine::StageState],
    cache: Option<&Cache>,
    selected: Option<&BTreeSet<usize>>,
    json: bool,
) -> Result<()> {
    let mut out = Stdout::default();
    // Whether an interrupted run of the stage's current key saved a state to resume from.
    let resumable = |s: &engine::StageState| {
        !s.fresh && s.key.zip(cache).is_some_and(|(key, cache)| cache.has_partial(&key))
    };
    let rows: Vec<(usize, &engine::StageState)> =
        states.iter().enumerate().filter(|(i, _)| selected.is_none_or(|s| s.contains(i))).collect();
    if json {
        let mut stages = Vec::new();
        for (i, s) in rows {
            let stage = &plan.stages[i];
            let mut reasons: Vec<String> = s.reasons.iter().map(|r| r.to_string()).collect();
            if let (Some(cache), Some(key), false) = (cache, s.key, s.fresh) {
                if let Some(f) = engine::failure::of_key(cache, plan, i, &key)? {
                    reasons.push(format!("its last run failed: {}", f.error.join(": ")));
                }
            }
            let mut row = json!({
                "name": stage.name,
                "fresh": s.fresh,
                "reasons": reasons,
                "resumable": resumable(s),
            });
            if !stage.axes.is_empty() {
                row["instance_of"] = json!(stage.instance_of);
                row["axes"] = json!(stage.axis_values);
            }
            stages.push(row);
        }
        out.json(&json!({ "stages": stages }));
        return Ok(());
    }
    for (i, s) in rows {
        let name = &plan.stages[i].name;
        if s.fresh {
            out.line(&format!("fresh  {name}"));
        } else {
            out.line(&format!("stale  {name}: {}", reasons(plan, i, s, cache)?.join("; ")));
        }
    }
    Ok(())
}

fn status(
    registry: &Registry,
    file: &Path,
    set: &[String],
    json: bool,
    cache_args: &CacheArgs,
) -> Result<u8> {
    let plan = load(registry, file, set)?;
    let store = reading_store(cache_args)?;
    let states = engine::assess(&plan, store_of(store.as_ref()), &BTreeSet::new())
        .context("cannot read the cache")?;
    print_status(&plan, &states, store.as_ref().map(|(c, _)| c), None, json)?;
    Ok(exit::OK)
}

/// The stages of `plan` grouped by the stage they are instances of, in plan order.
fn groups<'p>(plan: &'p Plan<'_>) -> Vec<(&'p str, Vec<usize>)> {
    let mut out: Vec<(&str, Vec<usize>)> = Vec::new();
    for (i, s) in plan.stages.iter().enumerate() {
        match out.iter_mut().find(|(b, _)| *b == s.instance_of) {
            Some((_, v)) => v.push(i),
            None => out.push((s.instance_of.as_str(), vec![i])),
        }
    }
    out
}

/// How an input reads in `dag`: `prior.voxels`, or `quality.scores[*]` for a gathered one.
fn input_text(plan: &Plan<'_>, input: &engine::Input) -> String {
    match input {
        engine::Input::One(src) => format!("{}.{}", plan.stages[src.stage].name, src.port),
        engine::Input::Gather(sources) => {
            let first = &sources[0];
            format!(
                "{}.{}[*] ({} instances)",
                plan.stages[first.stage].instance_of,
                first.port,
                sources.len()
            )
        }
    }
}

fn dag(plan: &Plan<'_>, format: DagFormat) -> String {
    let mut lines = Vec::new();
    let expanded = |i: usize| !plan.stages[i].axes.is_empty();
    // Node ids for dot and mermaid: the stage name, or `base_K` for its K-th instance.
    let mut ids = vec![String::new(); plan.stages.len()];
    for (base, members) in groups(plan) {
        for (k, &i) in members.iter().enumerate() {
            ids[i] = if expanded(i) { format!("{base}_{k}") } else { base.to_string() };
        }
    }
    let edges = || {
        plan.stages.iter().enumerate().flat_map(move |(i, s)| {
            s.inputs.iter().flat_map(move |(port, input)| {
                input
                    .sources()
                    .iter()
                    .map(move |src| (src.stage, src.port.as_str(), i, port.as_str()))
            })
        })
    };
    let over = |i: usize| plan.stages[i].axes.keys().cloned().collect::<Vec<_>>().join(", ");
    match format {
        DagFormat::Text => {
            for (base, members) in groups(plan) {
                let kind = plan.stages[members[0]].kind.kind();
                if !expanded(members[0]) {
                    lines.push(format!("{base} ({kind})"));
                    for (port, input) in &plan.stages[members[0]].inputs {
                        lines.push(format!("  {port} ← {}", input_text(plan, input)));
                    }
                    continue;
                }
                let n = members.len();
                let what = if n == 1 { "instance" } else { "instances" };
                lines.push(format!("{base} ({kind}): {n} {what} over {}", over(members[0])));
                for &i in &members {
                    lines.push(format!("  {}", plan.stages[i].name));
                    for (port, input) in &plan.stages[i].inputs {
                        lines.push(format!("    {port} ← {}", input_text(plan, input)));
                    }
                }
            }
        }
        DagFormat::Dot => {
            lines.push(format!("digraph \"{}\" {{", plan.name));
            lines.push("  rankdir=LR;".into());
            for (base, members) in groups(plan) {
                let kind = plan.stages[members[0]].kind.kind();
                if !expanded(members[0]) {
                    lines.push(format!("  \"{base}\" [label=\"{base}\\n({kind})\"];"));
                    continue;
                }
                lines.push(format!("  subgraph \"cluster_{base}\" {{"));
                lines.push(format!("    label=\"{base} ({kind}) over {}\";", over(members[0])));
                for &i in &members {
                    let label: Vec<String> =
                        plan.stages[i].axes.iter().map(|(a, v)| format!("{a}={v}")).collect();
                    lines.push(format!("    \"{}\" [label=\"{}\"];", ids[i], label.join("\\n")));
                }
                lines.push("  }".into());
            }
            for (from, from_port, to, port) in edges() {
                lines.push(format!(
                    "  \"{}\" -> \"{}\" [label=\"{from_port} → {port}\"];",
                    ids[from], ids[to]
                ));
            }
            lines.push("}".into());
        }
        DagFormat::Mermaid => {
            lines.push("flowchart LR".into());
            for (base, members) in groups(plan) {
                let kind = plan.stages[members[0]].kind.kind();
                if !expanded(members[0]) {
                    lines.push(format!("  {base}[\"{base}<br/>({kind})\"]"));
                    continue;
                }
                lines.push(format!(
                    "  subgraph {base} [\"{base} ({kind}) over {}\"]",
                    over(members[0])
                ));
                for &i in &members {
                    let label: Vec<String> =
                        plan.stages[i].axes.iter().map(|(a, v)| format!("{a}={v}")).collect();
                    lines.push(format!("    {}[\"{}\"]", ids[i], label.join("<br/>")));
                }
                lines.push("  end".into());
            }
            for (from, from_port, to, port) in edges() {
                lines.push(format!("  {} -->|{from_port} → {port}| {}", ids[from], ids[to]));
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
    let (body, gather) = match artifact.strip_suffix("[*]") {
        Some(b) => (b, true),
        None => (artifact, false),
    };
    let Some((stage, port)) = body.rsplit_once('.') else {
        return Err(Usage(format!(
            "`{artifact}` must be written `stage.port` (an instance: `stage@axis=value.port`; \
             every instance in one table: `stage.port[*]`)"
        ))
        .into());
    };
    let picked = plan.select(stage).map_err(Usage)?;
    if picked.len() > 1 && !gather {
        let names: Vec<&str> =
            picked.iter().take(3).map(|&i| plan.stages[i].name.as_str()).collect();
        return Err(Usage(format!(
            "`{stage}` has {} instances: name one (e.g. `{}.{port}`), or export them all as one \
             table with `{stage}.{port}[*]`",
            picked.len(),
            names[0]
        ))
        .into());
    }
    if gather && plan.stages[picked[0]].axes.is_empty() {
        return Err(Usage(format!("`[*]` gathers instances, but `{stage}` is not expanded")).into());
    }
    let i = picked[0];
    let Some(ty) = plan.output_type(i, port) else {
        let names: Vec<&str> = plan.stages[i].kind.outputs().iter().map(|p| p.name).collect();
        return Err(Usage(format!(
            "stage `{stage}` has no output port `{port}`{}",
            did_you_mean(suggest(port, names))
        ))
        .into());
    };
    if gather && ty.form != engine::Form::Table {
        return Err(Usage(format!("`[*]` gathers tables, but `{stage}.{port}` is a file")).into());
    }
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
    let store = reading_store(cache_args)?;
    let states = engine::assess(&plan, store_of(store.as_ref()), &BTreeSet::new())
        .context("cannot read the cache")?;
    let Some((_, cache)) = store else {
        return Err(Usage(format!("stage `{stage}` has no cached result for its current parameters and inputs; run the pipeline first")).into());
    };
    let mut members = Vec::with_capacity(picked.len());
    for &j in &picked {
        let name = &plan.stages[j].name;
        let Some(outputs) = states[j].outputs.as_ref() else {
            return Err(Usage(format!("stage `{name}` has no cached result for its current parameters and inputs; run the pipeline first")).into());
        };
        let Some(digest) = outputs.get(port).copied() else {
            return Err(Usage(format!(
                "the cached result of stage `{name}` has no output `{port}`; run the pipeline again"
            ))
            .into());
        };
        let bytes = cache.get_object(&digest).with_context(|| {
            format!("cannot read `{name}.{port}`; run the pipeline again to recompute it")
        })?;
        members.push((j, bytes));
    }
    let bytes = if gather {
        let mut tables = Vec::with_capacity(members.len());
        for (j, bytes) in members {
            let (batch, _) = engine::artifact::parquet_to_table(bytes).with_context(|| {
                format!("cannot read `{}.{port}` as a table", plan.stages[j].name)
            })?;
            tables.push((&plan.stages[j].axis_values, batch));
        }
        let refs: Vec<_> = tables.iter().map(|(t, b)| (*t, b)).collect();
        let table = engine::artifact::gather_tables(&refs)
            .with_context(|| format!("cannot gather `{artifact}`"))?;
        engine::artifact::table_to_parquet(&table, &ty)
            .with_context(|| format!("cannot write `{artifact}`"))?
    } else {
        members.remove(0).1
    };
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

fn gc(
    registry: &Registry,
    files: &[PathBuf],
    dry_run: bool,
    grace: Duration,
    cache_args: &CacheArgs,
) -> Result<u8> {
    let plans = files.iter().map(|f| load(registry, f, &[])).collect::<Result<Vec<_>>>()?;
    let dir = cache_dir(cache_args);
    let remote = open_remote(cache_args)?;
    let cache = match (existing_cache(cache_args)?, &remote) {
        (Some(c), _) => c,
        (None, Some(_)) => Cache::open(&dir)
            .with_context(|| format!("cannot open the cache `{}`", dir.display()))?,
        (None, None) => {
            return Err(Usage(format!("there is no cache at `{}`", dir.display())).into())
        }
    };
    // With a remote, the keys are those of the results either side has (what the remote has
    // is fetched to compute its dependents' keys).
    let layered = remote.map(|r| Layered::new(cache.clone(), r));
    let store: &dyn Store = match &layered {
        Some(l) => l,
        None => &cache,
    };
    let mut keep = BTreeSet::new();
    // The remote keeps the results the pipelines reach now; this machine's refs (the last
    // run of each stage here) keep local entries only.
    let mut keep_remote = BTreeSet::new();
    for plan in &plans {
        let states =
            engine::assess(plan, Some(store), &BTreeSet::new()).context("cannot read the cache")?;
        for (i, s) in states.iter().enumerate() {
            // A stale stage's key keeps what an interrupted run of it saved to resume from.
            if let Some(key) = s.key {
                keep.insert(key);
                keep_remote.insert(key);
            }
            if let Some(last) = cache.get_ref(&engine::fresh::ref_name(plan, i))? {
                keep.insert(last);
            }
        }
    }
    let report = cache.gc(&keep, dry_run).context("cannot collect garbage")?;
    let verb = if dry_run { "would remove" } else { "removed" };
    let mut out = Stdout::default();
    out.line(&format!(
        "{verb} {} entries, {} objects and {} partial states ({} bytes); kept {} entries and {} objects",
        report.entries_removed,
        report.objects_removed,
        report.partials_removed,
        report.bytes_freed,
        report.entries_kept,
        report.objects_kept
    ));
    if let Some(layered) = &layered {
        let remote = layered.remote();
        let r =
            remote.gc(&keep_remote, grace, dry_run).context("cannot collect garbage remotely")?;
        out.line(&format!(
            "remote {}: {verb} {} entries and {} objects ({} bytes); kept {} entries and {} objects",
            remote.url(),
            r.entries_removed,
            r.objects_removed,
            r.bytes_freed,
            r.entries_kept,
            r.objects_kept
        ));
    }
    Ok(exit::OK)
}

/// The remote of a `push` or `pull`, which needs one.
fn needed_remote(args: &CacheArgs, command: &str) -> Result<Remote> {
    open_remote(args)?.ok_or_else(|| {
        Usage(format!("`pipeline {command}` needs a remote cache: `--remote s3://BUCKET/PREFIX`"))
            .into()
    })
}

/// The entries that the given pipelines reach in `store` (key and entry, fresh stages only).
fn reached(
    registry: &Registry,
    files: &[PathBuf],
    set: &[String],
    store: &dyn Store,
) -> Result<Vec<(Digest, String)>> {
    let mut out = Vec::new();
    for f in files {
        let plan = load(registry, f, set)?;
        let states = engine::assess(&plan, Some(store), &BTreeSet::new())
            .context("cannot read the cache")?;
        for (i, s) in states.iter().enumerate() {
            if let (true, Some(key)) = (s.fresh, s.key) {
                out.push((key, format!("{}/{}", plan.name, plan.stages[i].name)));
            }
        }
    }
    Ok(out)
}

fn push(registry: &Registry, files: &[PathBuf], set: &[String], args: &CacheArgs) -> Result<u8> {
    let remote = needed_remote(args, "push")?;
    let dir = cache_dir(args);
    let Some(cache) = existing_cache(args)? else {
        return Err(Usage(format!("there is no cache at `{}`", dir.display())).into());
    };
    let mut pushed = 0;
    let mut there = 0;
    let mut seen = BTreeSet::new();
    let keys = reached(registry, files, set, &cache)?;
    // One listing of the bucket's entries instead of a HEAD per key; an entry that another
    // machine stores meanwhile is harmless (every put is create-only).
    let stored: BTreeSet<Digest> = if keys.is_empty() {
        BTreeSet::new()
    } else {
        remote.entry_keys().context("cannot push")?.into_iter().collect()
    };
    for (key, _) in keys {
        if !seen.insert(key) {
            continue;
        }
        if stored.contains(&key) {
            there += 1;
            continue;
        }
        let Some(entry) = cache.get_entry(&key)? else { continue };
        remote.push_entry(&key, &entry, &cache).context("cannot push")?;
        pushed += 1;
    }
    Stdout::default()
        .line(&format!("pushed {pushed} entries to {} ({there} were there already)", remote.url()));
    Ok(exit::OK)
}

fn pull(registry: &Registry, files: &[PathBuf], set: &[String], args: &CacheArgs) -> Result<u8> {
    let remote = needed_remote(args, "pull")?;
    let url = remote.url().to_string();
    let (cache, _) = open_store(&CacheArgs { cache_dir: args.cache_dir.clone(), remote: None })?;
    let here: BTreeSet<Digest> =
        reached(registry, files, set, &cache)?.into_iter().map(|(k, _)| k).collect();
    let layered = Layered::new(cache.clone(), remote);
    let all = reached(registry, files, set, &layered)?;
    let keys: BTreeSet<Digest> = all.iter().map(|(k, _)| *k).collect();
    let pulled = keys.difference(&here).count();
    let missing = {
        let mut n = 0;
        for f in files {
            let plan = load(registry, f, set)?;
            n += engine::assess(&plan, Some(&cache as &dyn Store), &BTreeSet::new())
                .context("cannot read the cache")?
                .iter()
                .filter(|s| !s.fresh)
                .count();
        }
        n
    };
    Stdout::default().line(&format!(
        "pulled {pulled} entries from {url}; {} were here already; {missing} stages have no result in either",
        here.len()
    ));
    Ok(exit::OK)
}
