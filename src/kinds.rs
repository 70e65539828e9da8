//! `pipeline stages` (the kinds with their ports and parameters) and `pipeline exec` (one kind
//! on files, outside any pipeline and cache).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context as _, Result};
use cache::{Cache, Store};
use engine::diag::{did_you_mean, suggest};
use engine::exec::{JobEnv, JobInput};
use engine::{
    Form, Job, JobOutcome, KeyDocument, NoProgress, Override, Port, Registry, Stage, KEY_FORMAT,
};
use serde_json::{json, Value};

use crate::output::Stdout;
use crate::{exit, Usage};

/// One parameter as `stages` shows it.
struct Param {
    name: String,
    ty: String,
    default: Value,
    doc: String,
}

fn resolve_ref<'a>(schema: &'a Value, root: &'a Value) -> &'a Value {
    match schema.get("$ref").and_then(Value::as_str) {
        Some(r) => {
            let name = r.rsplit('/').next().unwrap_or("");
            root.get("$defs")
                .or_else(|| root.get("definitions"))
                .and_then(|d| d.get(name))
                .unwrap_or(schema)
        }
        None => schema,
    }
}

fn type_name(schema: &Value, root: &Value) -> String {
    let s = resolve_ref(schema, root);
    if let Some(values) = s.get("enum").and_then(Value::as_array) {
        let names: Vec<String> = values
            .iter()
            .map(|v| v.as_str().map(str::to_string).unwrap_or_else(|| v.to_string()))
            .collect();
        return format!("one of {}", names.join("|"));
    }
    for key in ["oneOf", "anyOf"] {
        if let Some(options) = s.get(key).and_then(Value::as_array) {
            let consts: Vec<String> = options
                .iter()
                .filter_map(|o| {
                    o.get("const")
                        .map(|c| c.as_str().map(str::to_string).unwrap_or_else(|| c.to_string()))
                })
                .collect();
            if consts.len() == options.len() {
                return format!("one of {}", consts.join("|"));
            }
            let names: Vec<String> = options.iter().map(|o| type_name(o, root)).collect();
            return names.join(" or ");
        }
    }
    match s.get("type") {
        Some(Value::String(t)) => match (t.as_str(), s.get("format").and_then(Value::as_str)) {
            ("integer", Some(f)) => format!("integer ({f})"),
            ("array", _) => match s.get("items") {
                Some(items) => format!("list of {}", type_name(items, root)),
                None => "list".into(),
            },
            (t, _) => t.to_string(),
        },
        Some(Value::Array(ts)) => {
            ts.iter().filter_map(Value::as_str).collect::<Vec<_>>().join(" or ")
        }
        _ => s.get("title").and_then(Value::as_str).unwrap_or("any").to_string(),
    }
}

fn params(kind: &dyn Stage) -> Vec<Param> {
    let schema = kind.params_schema();
    let mut out = Vec::new();
    collect(&schema, &schema, &kind.defaults(), "", &mut out, 0);
    out
}

fn collect(
    schema: &Value,
    root: &Value,
    defaults: &Value,
    prefix: &str,
    out: &mut Vec<Param>,
    depth: usize,
) {
    let s = resolve_ref(schema, root);
    let Some(props) = s.get("properties").and_then(Value::as_object) else { return };
    let mut names: Vec<&String> = props.keys().collect();
    names.sort();
    for name in names {
        let p = &props[name];
        let full = if prefix.is_empty() { name.clone() } else { format!("{prefix}.{name}") };
        let default = defaults.get(name).cloned().unwrap_or(Value::Null);
        let target = resolve_ref(p, root);
        let doc = p
            .get("description")
            .or_else(|| target.get("description"))
            .and_then(Value::as_str)
            .unwrap_or("")
            .to_string();
        if target.get("properties").is_some() && depth < 4 {
            collect(target, root, &default, &full, out, depth + 1);
        } else {
            out.push(Param {
                name: full,
                ty: type_name(p, root),
                default,
                doc: doc.replace('\n', " "),
            });
        }
    }
}

fn port_json(p: &Port) -> Value {
    let form = match p.ty.form {
        Form::Table => "table".to_string(),
        Form::File { extension } => format!("file (.{extension})"),
    };
    json!({ "name": p.name, "type": p.ty.name, "form": form, "optional": p.optional, "variadic": p.variadic, "doc": p.doc })
}

fn port_line(p: &Port) -> String {
    let mut flags = String::new();
    if p.optional {
        flags.push_str(", optional");
    }
    if p.variadic {
        flags.push_str(", any names");
    }
    format!("    {:<12} {}{flags}  {}", p.name, p.ty.name, p.doc)
}

pub fn list(registry: &Registry, only: Option<&str>, as_json: bool) -> Result<u8> {
    let kinds: Vec<&dyn Stage> = match only {
        Some(name) => match registry.get(name) {
            Some(k) => vec![k],
            None => {
                return Err(Usage(format!(
                    "unknown stage kind `{name}`{}",
                    did_you_mean(registry.suggest(name))
                ))
                .into())
            }
        },
        None => registry.iter().collect(),
    };
    let mut out = Stdout::default();
    if as_json {
        let list: Vec<Value> = kinds
            .iter()
            .map(|k| {
                json!({
                    "kind": k.kind(),
                    "version": k.version(),
                    "doc": k.doc(),
                    "inputs": k.inputs().iter().map(port_json).collect::<Vec<_>>(),
                    "outputs": k.outputs().iter().map(port_json).collect::<Vec<_>>(),
                    "params": params(*k).iter().map(|p| json!({"name": p.name, "type": p.ty, "default": p.default, "doc": p.doc})).collect::<Vec<_>>(),
                })
            })
            .collect();
        out.json(&json!({ "kinds": list }));
        return Ok(exit::OK);
    }
    for (n, k) in kinds.iter().enumerate() {
        if n > 0 {
            out.line("");
        }
        out.line(&format!("{} (version {}): {}", k.kind(), k.version(), k.doc()));
        if !k.inputs().is_empty() {
            out.line("  inputs:");
            k.inputs().iter().for_each(|p| out.line(&port_line(p)));
        }
        out.line("  outputs:");
        k.outputs().iter().for_each(|p| out.line(&port_line(p)));
        let ps = params(*k);
        if !ps.is_empty() {
            out.line("  params:");
            for p in ps {
                out.line(&format!("    {:<12} {} = {}  {}", p.name, p.ty, p.default, p.doc));
            }
        }
    }
    Ok(exit::OK)
}

pub fn exec(
    registry: &Registry,
    kind: &str,
    inputs: &[String],
    set: &[String],
    seed: u64,
    out_dir: &Path,
) -> Result<u8> {
    let Some(stage) = registry.get(kind) else {
        return Err(Usage(format!(
            "unknown stage kind `{kind}`{}",
            did_you_mean(registry.suggest(kind))
        ))
        .into());
    };
    let mut raw = serde_json::Map::new();
    for s in set {
        let o = Override::parse_unscoped(s).map_err(Usage::from)?;
        o.apply(&mut raw).map_err(Usage::from)?;
    }
    let params = engine::plan::resolve_with_path(stage, &Value::Object(raw)).map_err(|e| {
        Usage(format!("stage kind `{kind}`: {}", engine::load::improve_message(&e.to_string())))
    })?;
    // The inputs go into a throwaway store, so that the kind runs as one job, exactly as in a
    // pipeline (panics caught, outputs checked against the declared ports).
    let scratch = tempfile::Builder::new()
        .prefix("pipeline-exec-")
        .tempdir()
        .context("cannot create a scratch directory")?;
    let cache =
        Cache::open(&scratch.path().join("cache")).context("cannot create the scratch cache")?;
    let store: Arc<dyn Store> = Arc::new(cache);
    let mut files = BTreeMap::new();
    let mut job_inputs = Vec::new();
    for spec in inputs {
        let Some((port, file)) = spec.split_once('=') else {
            return Err(Usage(format!("`--input {spec}` must be written `PORT=FILE`")).into());
        };
        if engine::plan::input_port(stage, port).is_none() {
            let names: Vec<&str> = stage.inputs().iter().map(|p| p.name).collect();
            return Err(Usage(format!(
                "stage kind `{kind}` has no input port `{port}`{}",
                did_you_mean(suggest(port, names))
            ))
            .into());
        }
        // Copied into the scratch store piece by piece: a large table need not fit in memory.
        let mut f =
            std::fs::File::open(file).map_err(|e| Usage(format!("cannot read `{file}`: {e}")))?;
        let mut writer = store.object_writer().context("cannot store the input")?;
        std::io::copy(&mut f, &mut writer)
            .map_err(|e| Usage(format!("cannot read `{file}`: {e}")))?;
        let digest = writer.commit().context("cannot store the input")?;
        files.insert(port.to_string(), file.to_string());
        job_inputs.push(JobInput {
            name: port.to_string(),
            port: port.to_string(),
            digest,
            tags: None,
        });
    }
    for p in stage.inputs() {
        if !p.optional && !p.variadic && !files.contains_key(p.name) {
            return Err(Usage(format!(
                "stage kind `{kind}` needs `--input {}=FILE` ({})",
                p.name, p.ty.name
            ))
            .into());
        }
    }
    let key_document = KeyDocument {
        format: KEY_FORMAT,
        kind: kind.to_string(),
        kind_version: stage.version(),
        params: params.clone(),
        inputs: job_inputs.iter().map(|i| (i.name.clone(), i.digest.to_string())).collect(),
        seed,
        external: stage.fingerprint(&params).ok().flatten(),
    };
    let job = Job { key_document, params, inputs: job_inputs, force: true, save_every: None };
    let env = JobEnv { progress: Arc::new(NoProgress), on_start: &|| {} };
    let outputs = match engine::execute(&job, stage, &store, &env) {
        JobOutcome::Done { outputs, .. } => outputs,
        JobOutcome::Undecodable { port, chain, .. } => {
            let file = files.get(&port).map(String::as_str).unwrap_or("?");
            let chain: Vec<String> = chain.into_iter().skip(1).collect();
            return Err(Usage(format!("input `{port}` (`{file}`): {}", chain.join(": "))).into());
        }
        JobOutcome::Failed { chain, .. } => {
            eprintln!("error: stage kind `{kind}` failed: {}", chain.join(": "));
            return Ok(exit::STAGE_FAILED);
        }
        JobOutcome::BadInput { input, digest, .. } => {
            anyhow::bail!("input `{input}` ({digest}) vanished from the scratch cache")
        }
        JobOutcome::Fatal(e) => return Err(e).context("the scratch cache failed"),
    };
    std::fs::create_dir_all(out_dir)
        .with_context(|| format!("cannot create `{}`", out_dir.display()))?;
    let mut out = Stdout::default();
    for port in stage.outputs() {
        let Some(digest) = outputs.get(port.name) else { continue };
        let path: PathBuf = match port.ty.form {
            Form::Table => out_dir.join(format!("{}.parquet", port.name)),
            Form::File { extension } => out_dir.join(format!("{}.{extension}", port.name)),
        };
        let mut object = store.open_object(digest).context("cannot read an output")?;
        let mut tmp = temp_in(out_dir)?;
        std::io::copy(&mut object, &mut tmp)
            .and_then(|_| tmp.as_file().sync_all())
            .with_context(|| format!("cannot write `{}`", path.display()))?;
        tmp.persist(&path)
            .map_err(|e| e.error)
            .with_context(|| format!("cannot write `{}`", path.display()))?;
        out.line(&path.display().to_string());
    }
    Ok(exit::OK)
}

fn temp_in(dir: &Path) -> Result<tempfile::NamedTempFile> {
    tempfile::Builder::new()
        .prefix(".pipeline-")
        .tempfile_in(dir)
        .with_context(|| format!("cannot write into `{}`", dir.display()))
}
