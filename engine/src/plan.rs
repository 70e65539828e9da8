//! Validation: a parsed [`Document`] (plus `--set` overrides) becomes a [`Plan`]: every kind
//! known, parameters resolved (defaults applied, ranges checked), every input connected to an
//! output of the same artifact type, the graph acyclic and ordered. Every problem found is a
//! [`Diagnostic`] pointing at the file; nothing runs unless the whole plan is valid.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

use petgraph::graph::{DiGraph, NodeIndex};
use serde_json::Value;

use crate::diag::{did_you_mean, suggest, Diagnostic, Diagnostics};
use crate::load::{improve, Document};
use crate::overrides::{Override, ORIGIN};
use crate::stage::{ArtifactType, Form, ParamError, Port, Registry, Stage};

/// A validated pipeline. Stages are in topological order (ties in file order); indices into
/// `stages` name stages everywhere else.
pub struct Plan<'r> {
    pub name: String,
    /// The pipeline file as the user named it.
    pub origin: String,
    pub stages: Vec<PlannedStage<'r>>,
    pub outputs: Vec<PlannedOutput>,
    /// Node weights are indices into `stages`; an edge runs from producer to consumer and
    /// carries the consumer's input port.
    pub graph: DiGraph<usize, String>,
}

/// One stage, ready to key and run.
pub struct PlannedStage<'r> {
    pub name: String,
    pub kind: &'r dyn Stage,
    /// Resolved parameters: defaults applied, overrides included, canonical.
    pub params: Value,
    pub seed: u64,
    /// Input port → where it comes from.
    pub inputs: BTreeMap<String, Source>,
    /// The kind's digest of what it reads from outside the cache ([`Stage::fingerprint`]).
    /// A failure to compute it leaves `None`: the stage then reports the problem when it runs.
    pub external: Option<String>,
}

/// The output a stage input is connected to.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Source {
    pub stage: usize,
    pub port: String,
}

/// One entry of `outputs:`.
#[derive(Clone, Debug)]
pub struct PlannedOutput {
    pub stage: usize,
    pub port: String,
    pub ty: ArtifactType,
    pub path: PathBuf,
}

impl Plan<'_> {
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.stages.iter().position(|s| s.name == name)
    }

    /// The stages each stage's inputs come from, deduplicated.
    pub fn dependencies(&self, stage: usize) -> BTreeSet<usize> {
        self.stages[stage].inputs.values().map(|s| s.stage).collect()
    }

    /// `roots` and every stage they depend on, transitively.
    pub fn with_ancestors(&self, roots: &BTreeSet<usize>) -> BTreeSet<usize> {
        let mut out = BTreeSet::new();
        let mut todo: Vec<usize> = roots.iter().copied().collect();
        while let Some(s) = todo.pop() {
            if out.insert(s) {
                todo.extend(self.dependencies(s));
            }
        }
        out
    }

    /// The artifact type of `stage`'s output `port`.
    pub fn output_type(&self, stage: usize, port: &str) -> Option<ArtifactType> {
        self.stages[stage].kind.outputs().iter().find(|p| p.name == port).map(|p| p.ty)
    }
}

/// Names of stages and pipelines: letters, digits, `_` and `-` (a dot would make `stage.port`
/// references ambiguous).
pub fn valid_name(name: &str) -> bool {
    !name.is_empty() && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

/// Describes an artifact type for messages: "`voxels` (table)".
pub fn describe(ty: &ArtifactType) -> String {
    match ty.form {
        Form::Table => format!("`{}` (table, version {})", ty.name, ty.version),
        Form::File { extension } => {
            format!("`{}` (.{extension} file, version {})", ty.name, ty.version)
        }
    }
}

/// Validate `doc` with `overrides` applied, against the kinds of `registry`.
pub fn plan<'r>(
    doc: &Document,
    registry: &'r Registry,
    overrides: &[Override],
) -> Result<Plan<'r>, Diagnostics> {
    let mut errors = Vec::new();
    let spec = &doc.spec;
    let order = doc.stage_order();

    if !valid_name(&spec.name) {
        errors.push(doc.at_value(
            &["name"],
            format!("pipeline name `{}` may hold only letters, digits, `_` and `-`", spec.name),
        ));
    }
    if spec.stages.is_empty() {
        errors.push(doc.at_key(&["stages"], "the pipeline has no stages"));
    }
    for o in overrides {
        if !spec.stages.contains_key(&o.stage) {
            errors.push(Diagnostic::plain(
                ORIGIN,
                format!(
                    "`--set {}` names stage `{}`, which the pipeline does not have{}",
                    o.raw,
                    o.stage,
                    did_you_mean(suggest(&o.stage, spec.stages.keys().map(String::as_str)))
                ),
            ));
        }
    }

    // Kinds and parameters.
    let mut kinds: BTreeMap<&str, &'r dyn Stage> = BTreeMap::new();
    let mut params: BTreeMap<&str, Value> = BTreeMap::new();
    for name in order.iter().map(String::as_str) {
        let stage = &spec.stages[name];
        if !valid_name(name) {
            errors.push(doc.at_key(
                &["stages", name],
                format!("stage name `{name}` may hold only letters, digits, `_` and `-`"),
            ));
        }
        let Some(kind) = registry.get(&stage.kind) else {
            errors.push(doc.at_value(
                &["stages", name, "kind"],
                format!(
                    "unknown stage kind `{}`{}",
                    stage.kind,
                    did_you_mean(registry.suggest(&stage.kind))
                ),
            ));
            continue;
        };
        kinds.insert(name, kind);
        match resolve_params(doc, name, kind, stage.with.as_ref(), overrides) {
            Ok(p) => {
                params.insert(name, p);
            }
            Err(d) => errors.push(d),
        }
    }

    // Inputs.
    let mut inputs: BTreeMap<&str, BTreeMap<String, (String, String)>> = BTreeMap::new();
    for name in order.iter().map(String::as_str) {
        let Some(kind) = kinds.get(name) else { continue };
        let stage = &spec.stages[name];
        let mut connected = BTreeMap::new();
        let mut variadic_used = false;
        for (port, reference) in &stage.inputs {
            let here = ["stages", name, "inputs", port.as_str()];
            let Some(target) = input_port(*kind, port) else {
                let names: Vec<&str> = kind.inputs().iter().map(|p| p.name).collect();
                errors.push(doc.at_key(
                    &here,
                    format!(
                        "stage kind `{}` has no input port `{port}`{}",
                        kind.kind(),
                        did_you_mean(suggest(port, names.iter().copied()))
                            .if_empty(|| format!(" (its inputs: {})", list_or_none(&names)))
                    ),
                ));
                continue;
            };
            variadic_used |= target.variadic;
            let Some((from, from_port)) = reference.split_once('.') else {
                errors.push(doc.at_value(
                    &here,
                    format!("input `{port}` must be written `stage.port`, not `{reference}`"),
                ));
                continue;
            };
            if from == name {
                errors.push(doc.at_value(
                    &here,
                    format!("cycle: stage `{name}` takes its own output `{reference}`"),
                ));
                continue;
            }
            if !spec.stages.contains_key(from) {
                errors.push(doc.at_value(
                    &here,
                    format!(
                        "input `{port}` names stage `{from}`, which the pipeline does not have{}",
                        did_you_mean(suggest(from, spec.stages.keys().map(String::as_str)))
                    ),
                ));
                continue;
            }
            let Some(from_kind) = kinds.get(from) else { continue };
            let Some(out) = from_kind.outputs().iter().find(|p| p.name == from_port) else {
                let names: Vec<&str> = from_kind.outputs().iter().map(|p| p.name).collect();
                errors.push(doc.at_value(
                    &here,
                    format!(
                        "stage `{from}` (kind `{}`) has no output port `{from_port}`{}",
                        from_kind.kind(),
                        did_you_mean(suggest(from_port, names.iter().copied()))
                            .if_empty(|| format!(" (its outputs: {})", list_or_none(&names)))
                    ),
                ));
                continue;
            };
            if out.ty != target.ty {
                errors.push(doc.at_value(
                    &here,
                    format!(
                        "input `{port}` of stage `{name}` (kind `{}`) takes {}, but `{reference}` is {}",
                        kind.kind(),
                        describe(&target.ty),
                        describe(&out.ty)
                    ),
                ));
                continue;
            }
            connected.insert(port.clone(), (from.to_string(), from_port.to_string()));
        }
        for p in kind.inputs() {
            let missing = if p.variadic {
                !variadic_used
            } else {
                !p.optional && !stage.inputs.contains_key(p.name)
            };
            if missing {
                let what = if p.variadic { " (one or more inputs of any name)" } else { "" };
                errors.push(doc.at_key(
                    &["stages", name, "kind"],
                    format!(
                        "stage `{name}` (kind `{}`) needs input `{}`{what}: {}",
                        kind.kind(),
                        p.name,
                        describe(&p.ty)
                    ),
                ));
            }
        }
        inputs.insert(name, connected);
    }

    if !errors.is_empty() {
        return Err(Diagnostics(errors));
    }

    // Graph and order: Kahn's algorithm, taking ready stages in file order.
    let position: BTreeMap<&str, usize> =
        order.iter().enumerate().map(|(i, n)| (n.as_str(), i)).collect();
    let mut indegree: Vec<usize> = vec![0; order.len()];
    let mut consumers: Vec<Vec<usize>> = vec![Vec::new(); order.len()];
    for (name, ins) in &inputs {
        let deps: BTreeSet<usize> = ins.values().map(|(from, _)| position[from.as_str()]).collect();
        indegree[position[name]] = deps.len();
        for d in deps {
            consumers[d].push(position[name]);
        }
    }
    let mut ready: BTreeSet<usize> = (0..order.len()).filter(|&i| indegree[i] == 0).collect();
    let mut topo = Vec::with_capacity(order.len());
    while let Some(i) = ready.pop_first() {
        topo.push(i);
        for &c in &consumers[i] {
            indegree[c] -= 1;
            if indegree[c] == 0 {
                ready.insert(c);
            }
        }
    }
    if topo.len() < order.len() {
        let stuck: BTreeSet<usize> = (0..order.len()).filter(|i| !topo.contains(i)).collect();
        let cycle = find_cycle(&stuck, &consumers);
        let names: Vec<&str> = cycle.iter().map(|&i| order[i].as_str()).collect();
        let first = names[0];
        return Err(doc
            .at_key(&["stages", first, "inputs"], format!("cycle: {} → {first}", names.join(" → ")))
            .into());
    }

    let rank: BTreeMap<&str, usize> =
        topo.iter().enumerate().map(|(r, &i)| (order[i].as_str(), r)).collect();
    let mut stages = Vec::with_capacity(topo.len());
    let mut graph = DiGraph::new();
    let nodes: Vec<NodeIndex> = (0..topo.len()).map(|r| graph.add_node(r)).collect();
    for &i in &topo {
        let name = &order[i];
        let stage = &spec.stages[name];
        let ins: BTreeMap<String, Source> = inputs[name.as_str()]
            .iter()
            .map(|(port, (from, from_port))| {
                (port.clone(), Source { stage: rank[from.as_str()], port: from_port.clone() })
            })
            .collect();
        for (port, source) in &ins {
            graph.add_edge(nodes[source.stage], nodes[stages.len()], port.clone());
        }
        let kind = kinds[name.as_str()];
        let params = params.remove(name.as_str()).unwrap_or(Value::Null);
        let external = kind.fingerprint(&params).ok().flatten();
        stages.push(PlannedStage {
            name: name.clone(),
            kind,
            params,
            seed: stage.seed.or(spec.seed).unwrap_or(0),
            inputs: ins,
            external,
        });
    }

    // Outputs.
    let mut outputs = Vec::new();
    for (reference, path) in &spec.outputs {
        let here = ["outputs", reference.as_str()];
        let found = reference.split_once('.').and_then(|(s, p)| Some((rank.get(s)?, s, p)));
        let Some((&stage, s, port)) = found else {
            errors.push(doc.at_key(
                &here,
                format!(
                    "output `{reference}` must name `stage.port` of a stage in the pipeline{}",
                    did_you_mean(suggest(
                        reference.split('.').next().unwrap_or(""),
                        order.iter().map(String::as_str)
                    ))
                ),
            ));
            continue;
        };
        let Some(ty) = stages[stage].kind.outputs().iter().find(|p| p.name == port).map(|p| p.ty)
        else {
            let names: Vec<&str> = stages[stage].kind.outputs().iter().map(|p| p.name).collect();
            errors.push(doc.at_key(
                &here,
                format!(
                    "stage `{s}` has no output port `{port}`{}",
                    did_you_mean(suggest(port, names.iter().copied()))
                ),
            ));
            continue;
        };
        if path.trim().is_empty() {
            errors.push(doc.at_value(&here, format!("output `{reference}` needs a path")));
            continue;
        }
        outputs.push(PlannedOutput {
            stage,
            port: port.to_string(),
            ty,
            path: PathBuf::from(path),
        });
    }
    if !errors.is_empty() {
        return Err(Diagnostics(errors));
    }
    Ok(Plan { name: spec.name.clone(), origin: doc.origin.clone(), stages, outputs, graph })
}

/// The port of `kind` that input `name` connects to: the named port, or else its variadic one.
pub fn input_port(kind: &dyn Stage, name: &str) -> Option<&'static Port> {
    let ports = kind.inputs();
    ports
        .iter()
        .find(|p| p.name == name && !p.variadic)
        .or_else(|| ports.iter().find(|p| p.variadic))
}

fn list_or_none(names: &[&str]) -> String {
    if names.is_empty() {
        "none".to_string()
    } else {
        names.iter().map(|n| format!("`{n}`")).collect::<Vec<_>>().join(", ")
    }
}

trait IfEmpty {
    fn if_empty(self, f: impl FnOnce() -> String) -> String;
}

impl IfEmpty for String {
    fn if_empty(self, f: impl FnOnce() -> String) -> String {
        if self.is_empty() {
            f()
        } else {
            self
        }
    }
}

/// One cycle among `stuck` (stages that Kahn's algorithm could not order), as a path of
/// stage positions in dependency order.
fn find_cycle(stuck: &BTreeSet<usize>, consumers: &[Vec<usize>]) -> Vec<usize> {
    // Every stuck stage has a stuck dependency; walk consumer edges until a stage repeats.
    let start = *stuck.iter().next().unwrap_or(&0);
    let mut path = vec![start];
    let mut seen = BTreeMap::from([(start, 0usize)]);
    let mut here = start;
    loop {
        let Some(&next) = consumers[here].iter().filter(|c| stuck.contains(c)).min() else {
            return path;
        };
        if let Some(&at) = seen.get(&next) {
            return path[at..].to_vec();
        }
        seen.insert(next, path.len());
        path.push(next);
        here = next;
    }
}

/// Build the `with:` object of `name` with its overrides and resolve it through the kind.
fn resolve_params(
    doc: &Document,
    name: &str,
    kind: &dyn Stage,
    with: Option<&Value>,
    overrides: &[Override],
) -> Result<Value, Diagnostic> {
    let mut raw = match with {
        None | Some(Value::Null) => serde_json::Map::new(),
        Some(Value::Object(m)) => m.clone(),
        Some(_) => {
            return Err(doc.at_value(
                &["stages", name, "with"],
                format!("`with` of stage `{name}` must be a mapping of parameters"),
            ))
        }
    };
    let defaults = kind.defaults();
    let mine: Vec<&Override> = overrides.iter().filter(|o| o.stage == name).collect();
    for o in &mine {
        let known: Vec<&str> = defaults
            .as_object()
            .map(|m| m.keys().map(String::as_str).collect())
            .unwrap_or_default();
        if !known.contains(&o.path[0].as_str()) {
            return Err(Diagnostic::plain(
                ORIGIN,
                format!(
                    "`--set {}`: stage `{name}` (kind `{}`) has no parameter `{}`{}",
                    o.raw,
                    kind.kind(),
                    o.path[0],
                    did_you_mean(suggest(&o.path[0], known))
                ),
            ));
        }
        o.apply(&mut raw)?;
    }
    let raw = Value::Object(raw);
    kind.resolve(&raw).map_err(|e| {
        let path = failing_path(kind, &raw, &e);
        let dotted = path.join(".");
        let unknown = e.message.starts_with("unknown field");
        let message = if unknown {
            let improved = improve(&e.message);
            let hint = improved.strip_prefix(e.message.as_str()).unwrap_or("");
            format!("stage `{name}` (kind `{}`): unknown parameter `{dotted}`{hint}", kind.kind())
        } else if dotted.is_empty() {
            format!("stage `{name}` (kind `{}`): {}", kind.kind(), e.message)
        } else {
            format!(
                "stage `{name}` (kind `{}`): parameter `{dotted}`: {}",
                kind.kind(),
                strip_param_prefix(&e.message)
            )
        };
        if let Some(o) = mine.iter().find(|o| !path.is_empty() && path.starts_with(&o.path)) {
            return Diagnostic::plain(ORIGIN, format!("`--set {}`: {message}", o.raw));
        }
        let mut at: Vec<&str> = vec!["stages", name, "with"];
        at.extend(path.iter().map(String::as_str));
        if unknown {
            doc.at_key(&at, message)
        } else {
            doc.at_value(&at, message)
        }
    })
}

fn strip_param_prefix(message: &str) -> &str {
    message
        .strip_prefix("parameter `")
        .and_then(|m| m.split_once("`: ").map(|(_, r)| r))
        .unwrap_or(message)
}

/// The dotted parameter path a [`ParamError`] is about. Kinds give it for range errors;
/// serde's type errors name no field, so the path is found by resolving each key alone
/// (descending into nested mappings while the lone key still fails).
fn failing_path(kind: &dyn Stage, raw: &Value, e: &ParamError) -> Vec<String> {
    if !e.path.is_empty() && !e.message.starts_with("unknown field") {
        return e.path.split('.').map(str::to_string).collect();
    }
    let mut prefix: Vec<String> = Vec::new();
    let mut here = raw;
    while let Some(map) = here.as_object() {
        let found = map.iter().find(|(k, v)| {
            let mut path = prefix.clone();
            path.push((*k).clone());
            kind.resolve(&nest(&path, v)).is_err()
        });
        let Some((k, v)) = found else { break };
        prefix.push(k.clone());
        here = v;
    }
    if prefix.is_empty() && !e.path.is_empty() {
        prefix.push(e.path.clone());
    }
    prefix
}

/// `{p0: {p1: … leaf}}`.
fn nest(path: &[String], leaf: &Value) -> Value {
    path.iter()
        .rev()
        .fold(leaf.clone(), |acc, k| Value::Object(serde_json::Map::from_iter([(k.clone(), acc)])))
}
