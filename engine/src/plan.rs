//! Validation: a parsed [`Document`] (plus `--set` overrides) becomes a [`Plan`]: every kind
//! known, parameters resolved (defaults applied, ranges checked), every input connected to an
//! output of the same artifact type, the graph acyclic and ordered, and every stage with a
//! `matrix:` expanded into its instances (see [`crate::matrix`]). Every problem found is a
//! [`Diagnostic`] pointing at the file; nothing runs unless the whole plan is valid.
//!
//! Expansion follows the graph: a stage that takes one output of an expanded stage expands the
//! same way, instance for instance (its inputs pair by axis values); `stage.port[*]` gathers every
//! instance into one input (a table with the axis columns added, see
//! [`crate::artifact::gather_tables`]). A stage's own axes multiply the ones it inherits.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::PathBuf;

use petgraph::graph::{DiGraph, NodeIndex};
use serde_json::Value;

use crate::diag::{did_you_mean, suggest, Diagnostic, Diagnostics, IfEmpty};
use crate::load::{improve, Document};
use crate::matrix::{self, Assignment, Axis};
use crate::overrides::{Override, ORIGIN};
use crate::stage::{ArtifactType, Form, ParamError, Port, Registry, Stage};

/// A validated pipeline. Stages (instances, for expanded stages) are in topological order
/// (ties in file order, instances of one stage together); indices into `stages` name stages
/// everywhere else.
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

/// One stage instance, ready to key and run.
pub struct PlannedStage<'r> {
    /// The instance name: the stage's name, with `@axis=value,…` when it is expanded.
    pub name: String,
    /// The stage's name as written in the file.
    pub instance_of: String,
    /// Axis name → the value's label (empty for a stage that is not expanded).
    pub axes: BTreeMap<String, String>,
    /// Axis name → the value's tag (what a gathered table's axis column holds).
    pub axis_values: BTreeMap<String, Value>,
    pub kind: &'r dyn Stage,
    /// Resolved parameters: defaults applied, overrides and matrix values included, canonical.
    pub params: Value,
    pub seed: u64,
    /// Input port → where it comes from.
    pub inputs: BTreeMap<String, Input>,
    /// The kind's digest of what it reads from outside the cache ([`Stage::fingerprint`]).
    /// A failure to compute it leaves `None`: the stage then reports the problem when it runs.
    pub external: Option<String>,
    /// What a cluster job of this stage asks for: the `resources:` block over the kind's
    /// defaults ([`Stage::needs`]). Not part of the key.
    pub resources: crate::spec::Resources,
}

/// The output a stage input is connected to.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Source {
    pub stage: usize,
    pub port: String,
}

/// What feeds one input port.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Input {
    /// One output.
    One(Source),
    /// `stage.port[*]`: the port of every instance of a stage, in the order of their axis values.
    Gather(Vec<Source>),
}

impl Input {
    /// The outputs it reads.
    pub fn sources(&self) -> &[Source] {
        match self {
            Input::One(s) => std::slice::from_ref(s),
            Input::Gather(v) => v,
        }
    }
}

/// One input artifact of a stage, as keys and execution see it: a plain input is named by its
/// port; each member of a gathered input by [`gather_member`].
#[derive(Clone, Debug)]
pub struct InputSlot<'a> {
    /// The name in the key document.
    pub key: String,
    pub port: &'a str,
    pub source: &'a Source,
    /// For a member of a gathered input: its axis values.
    pub tags: Option<&'a BTreeMap<String, Value>>,
}

/// The key-document name of one member of a gathered input: `port[{"seed":3}]` (the tags as
/// canonical JSON, so that every member has its own exact name).
pub fn gather_member(port: &str, tags: &BTreeMap<String, Value>) -> String {
    format!("{port}[{}]", serde_json::to_string(tags).unwrap_or_default())
}

/// `port[{"seed":3,"w":"a"}]` as people read it: `port[seed=3,w=a]`; other names unchanged.
pub fn show_input_name(name: &str) -> String {
    let parsed = name.strip_suffix(']').and_then(|n| n.split_once('[')).and_then(|(port, json)| {
        let tags: BTreeMap<String, Value> = serde_json::from_str(json).ok()?;
        let parts: Vec<String> = tags
            .iter()
            .map(|(k, v)| match v {
                Value::String(s) => format!("{k}={s}"),
                v => format!("{k}={v}"),
            })
            .collect();
        Some(format!("{port}[{}]", parts.join(",")))
    });
    parsed.unwrap_or_else(|| name.to_string())
}

/// One file written from `outputs:`.
#[derive(Clone, Debug)]
pub struct PlannedOutput {
    /// The instance it copies, or every instance of a gathered output, in gather order.
    pub from: Vec<usize>,
    /// `stage.port[*]`: one table of every instance's rows with the axis columns added.
    pub gather: bool,
    pub port: String,
    pub ty: ArtifactType,
    pub path: PathBuf,
}

impl Plan<'_> {
    /// The index of the stage (or instance) named exactly `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.stages.iter().position(|s| s.name == name)
    }

    /// The instances a selector names: an instance name (`gan@seed=3`), a stage name (every
    /// instance of it), or a stage with some of its axes (`gan@seed=3` when `gan` also has a
    /// `width` axis).
    pub fn select(&self, selector: &str) -> Result<Vec<usize>, String> {
        if let Some(i) = self.index_of(selector) {
            return Ok(vec![i]);
        }
        let (base, filter) = match selector.split_once('@') {
            Some((b, f)) => (b, Some(f)),
            None => (selector, None),
        };
        let of_base: Vec<usize> =
            (0..self.stages.len()).filter(|&i| self.stages[i].instance_of == base).collect();
        if of_base.is_empty() {
            let names: BTreeSet<&str> =
                self.stages.iter().map(|s| s.instance_of.as_str()).collect();
            return Err(format!(
                "the pipeline has no stage `{base}`{}",
                did_you_mean(suggest(base, names.iter().copied()))
            ));
        }
        let Some(filter) = filter else { return Ok(of_base) };
        let axes = &self.stages[of_base[0]].axes;
        let mut want = BTreeMap::new();
        for part in filter.split(',') {
            let Some((axis, label)) = part.split_once('=') else {
                return Err(format!("`{selector}`: write the axes as `axis=value`, not `{part}`"));
            };
            if !axes.contains_key(axis) {
                let names: Vec<&str> = axes.keys().map(String::as_str).collect();
                return Err(format!(
                    "`{selector}`: stage `{base}` has no axis `{axis}`{}",
                    axis_hint(axis, &names)
                ));
            }
            want.insert(axis, label);
        }
        let found: Vec<usize> = of_base
            .into_iter()
            .filter(|&i| {
                want.iter()
                    .all(|(a, l)| self.stages[i].axes.get(*a).map(String::as_str) == Some(*l))
            })
            .collect();
        if found.is_empty() {
            let names: Vec<&str> = self
                .stages
                .iter()
                .filter(|s| s.instance_of == base)
                .map(|s| s.name.as_str())
                .collect();
            return Err(format!(
                "stage `{base}` has no instance `{selector}`{}",
                did_you_mean(suggest(selector, names.iter().copied()))
            ));
        }
        Ok(found)
    }

    /// The stages each stage's inputs come from, deduplicated.
    pub fn dependencies(&self, stage: usize) -> BTreeSet<usize> {
        self.stages[stage].inputs.values().flat_map(|i| i.sources()).map(|s| s.stage).collect()
    }

    /// Every input artifact of `stage`, in key order.
    pub fn input_slots(&self, stage: usize) -> Vec<InputSlot<'_>> {
        let mut out = Vec::new();
        for (port, input) in &self.stages[stage].inputs {
            match input {
                Input::One(source) => {
                    out.push(InputSlot { key: port.clone(), port, source, tags: None })
                }
                Input::Gather(sources) => {
                    for source in sources {
                        let tags = &self.stages[source.stage].axis_values;
                        out.push(InputSlot {
                            key: gather_member(port, tags),
                            port,
                            source,
                            tags: Some(tags),
                        });
                    }
                }
            }
        }
        out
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

    /// Whether any stage is expanded.
    pub fn has_instances(&self) -> bool {
        self.stages.iter().any(|s| !s.axes.is_empty())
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

/// "; did you mean `seed`?", or the stage's axes, or that it has none.
fn axis_hint(axis: &str, names: &[&str]) -> String {
    did_you_mean(suggest(axis, names.iter().copied())).if_empty(|| {
        if names.is_empty() {
            " (it is not expanded)".to_string()
        } else {
            format!(" (its axes: {})", names.join(", "))
        }
    })
}

/// `stage.port` or `stage.port[*]`.
fn parse_reference(reference: &str) -> Option<(&str, &str, bool)> {
    let r = reference.trim();
    let (r, gather) = match r.strip_suffix("[*]") {
        Some(r) => (r, true),
        None => (r, false),
    };
    let (from, port) = r.split_once('.')?;
    Some((from, port, gather))
}

/// A connection between two stages as written: producer, its port, and whether it gathers.
#[derive(Clone, Debug)]
struct Link {
    from: String,
    port: String,
    gather: bool,
}

/// An override with its stage part resolved: which instances it applies to, and the
/// parameter path.
struct Targeted<'o> {
    o: &'o Override,
    /// Axis name → label that an instance must have (empty: every instance).
    filter: BTreeMap<String, String>,
    path: Vec<String>,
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
        let base = o.stage.split('@').next().unwrap_or("");
        if !spec.stages.contains_key(base) {
            errors.push(Diagnostic::plain(
                ORIGIN,
                format!(
                    "`--set {}` names stage `{base}`, which the pipeline does not have{}",
                    o.raw,
                    did_you_mean(suggest(base, spec.stages.keys().map(String::as_str)))
                ),
            ));
        } else if o.path[0] == "matrix" && o.stage.contains('@') {
            errors.push(Diagnostic::plain(
                ORIGIN,
                format!(
                    "`--set {}`: the matrix belongs to stage `{base}`, not to one instance; \
                     write `--set {base}.matrix…`",
                    o.raw
                ),
            ));
        }
    }

    // Kinds and own axes.
    let mut kinds: BTreeMap<&str, &'r dyn Stage> = BTreeMap::new();
    let mut own_axes: BTreeMap<&str, Vec<Axis>> = BTreeMap::new();
    for name in order.iter().map(String::as_str) {
        let stage = &spec.stages[name];
        if !valid_name(name) {
            errors.push(doc.at_key(
                &["stages", name],
                format!("stage name `{name}` may hold only letters, digits, `_` and `-`"),
            ));
        }
        match stage_axes(doc, name, overrides) {
            Ok(axes) => {
                own_axes.insert(name, axes);
            }
            Err(d) => errors.push(d),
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
    }

    // Inputs.
    let mut inputs: BTreeMap<&str, BTreeMap<String, Link>> = BTreeMap::new();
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
            let Some((from, from_port, gather)) = parse_reference(reference) else {
                errors.push(doc.at_value(
                    &here,
                    format!(
                        "input `{port}` must be written `stage.port` (or `stage.port[*]` to \
                         gather every instance), not `{reference}`"
                    ),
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
                let hint = if from.contains('@') {
                    format!(
                        "; inputs name stages, not instances: `{}.{from_port}` follows the \
                         instances of `{}`",
                        from.split('@').next().unwrap_or(""),
                        from.split('@').next().unwrap_or("")
                    )
                } else {
                    did_you_mean(suggest(from, spec.stages.keys().map(String::as_str)))
                };
                errors.push(doc.at_value(
                    &here,
                    format!("input `{port}` names stage `{from}`, which the pipeline does not have{hint}"),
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
            if gather && out.ty.form != Form::Table {
                errors.push(doc.at_value(
                    &here,
                    format!(
                        "`[*]` gathers tables, but `{from}.{from_port}` is {}",
                        describe(&out.ty)
                    ),
                ));
                continue;
            }
            connected.insert(
                port.clone(),
                Link { from: from.to_string(), port: from_port.to_string(), gather },
            );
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

    // Order of the stages: each after the stages it reads, otherwise in file order.
    let topo = match stage_order(&order, &inputs) {
        Ok(topo) => topo,
        Err(cycle) => {
            let names: Vec<&str> = cycle.iter().map(|&i| order[i].as_str()).collect();
            let first = names[0];
            return Err(doc
                .at_key(
                    &["stages", first, "inputs"],
                    format!("cycle: {} → {first}", names.join(" → ")),
                )
                .into());
        }
    };

    // Expansion, stage by stage in order.
    let mut stages: Vec<PlannedStage<'r>> = Vec::new();
    let mut assignments: Vec<Assignment> = Vec::new();
    let mut by_name: HashMap<String, usize> = HashMap::new();
    let mut instances_of: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    let mut axis_names: BTreeMap<&str, BTreeSet<String>> = BTreeMap::new();
    for &i in &topo {
        let name = order[i].as_str();
        let stage = &spec.stages[name];
        let kind = kinds[name];
        let links = &inputs[name];
        if links.values().any(|l| !instances_of.contains_key(l.from.as_str())) {
            continue; // a producer failed to expand; its error is reported
        }
        let Some(own) = own_axes.get(name) else { continue };
        let combos =
            match inherited(doc, name, links, &axis_names, &instances_of, &assignments, own) {
                Ok(c) => c,
                Err(d) => {
                    errors.push(d);
                    continue;
                }
            };
        let all_axes: BTreeMap<String, Vec<String>> = {
            let mut m: BTreeMap<String, Vec<String>> = BTreeMap::new();
            for a in combos.iter().flat_map(|c| c.iter()) {
                let labels = m.entry(a.0.clone()).or_default();
                if !labels.contains(&a.1.label) {
                    labels.push(a.1.label.clone());
                }
            }
            for axis in own {
                m.insert(axis.name.clone(), axis.values.iter().map(|v| v.label.clone()).collect());
            }
            m
        };
        let mine = match target_overrides(name, overrides, &all_axes) {
            Ok(m) => m,
            Err(d) => {
                errors.push(d);
                continue;
            }
        };
        let own_product = matrix::product(own);
        let mut fingerprints: HashMap<String, Option<String>> = HashMap::new();
        let mut list = Vec::with_capacity(combos.len() * own_product.len());
        let mut failed = false;
        'instances: for combo in &combos {
            for own_choice in &own_product {
                let mut assignment = combo.clone();
                assignment.extend(own_choice.iter().map(|(k, v)| (k.clone(), v.clone())));
                let instance = matrix::instance_name(name, &assignment);
                let applying: Vec<&Targeted<'_>> = mine
                    .iter()
                    .filter(|t| {
                        t.filter
                            .iter()
                            .all(|(a, l)| assignment.get(a).is_some_and(|v| &v.label == l))
                    })
                    .collect();
                let params = match resolve_params(
                    doc,
                    name,
                    &instance,
                    kind,
                    stage.with.as_ref(),
                    &applying,
                    &assignment,
                ) {
                    Ok(p) => p,
                    Err(d) => {
                        errors.push(d);
                        failed = true;
                        break 'instances;
                    }
                };
                let seed = match assignment.get("seed") {
                    Some(v) => match v.value.as_u64() {
                        Some(s) => s,
                        None => {
                            let at = own
                                .iter()
                                .find(|a| a.name == "seed")
                                .and_then(|a| a.values.iter().position(|x| x.label == v.label));
                            let message = format!(
                                "axis `seed` sets the instances' seeds, so its values must be \
                                 whole numbers ≥ 0, not {}",
                                v.value
                            );
                            errors.push(match at {
                                Some(p) => doc.at_value(
                                    &["stages", name, "matrix", "seed", &p.to_string()],
                                    message,
                                ),
                                None => doc.at_key(&["stages", name, "inputs"], message),
                            });
                            failed = true;
                            break 'instances;
                        }
                    },
                    None => stage.seed.or(spec.seed).unwrap_or(0),
                };
                let mut ins = BTreeMap::new();
                for (port, link) in links {
                    let sources = &instances_of[link.from.as_str()];
                    let input = if link.gather {
                        Input::Gather(
                            gather_order(&stages, sources)
                                .into_iter()
                                .map(|s| Source { stage: s, port: link.port.clone() })
                                .collect(),
                        )
                    } else if axis_names[link.from.as_str()].is_empty() {
                        Input::One(Source { stage: sources[0], port: link.port.clone() })
                    } else {
                        let restricted: Assignment = assignment
                            .iter()
                            .filter(|(k, _)| axis_names[link.from.as_str()].contains(*k))
                            .map(|(k, v)| (k.clone(), v.clone()))
                            .collect();
                        let wanted = matrix::instance_name(&link.from, &restricted);
                        let Some(&s) = by_name.get(&wanted) else {
                            errors.push(doc.at_value(
                                &["stages", name, "inputs", port],
                                format!(
                                    "instance `{instance}` takes `{}.{}` from instance `{wanted}`, \
                                     which stage `{}` does not have: inputs of one instance pair by \
                                     axis values, so the stages must list the same values",
                                    link.from, link.port, link.from
                                ),
                            ));
                            failed = true;
                            break 'instances;
                        };
                        Input::One(Source { stage: s, port: link.port.clone() })
                    };
                    ins.insert(port.clone(), input);
                }
                let canonical = params.to_string();
                let external = fingerprints
                    .entry(canonical)
                    .or_insert_with(|| kind.fingerprint(&params).ok().flatten())
                    .clone();
                list.push((
                    PlannedStage {
                        name: instance,
                        instance_of: name.to_string(),
                        axes: assignment
                            .iter()
                            .map(|(k, v)| (k.clone(), v.label.clone()))
                            .collect(),
                        axis_values: assignment
                            .iter()
                            .map(|(k, v)| (k.clone(), v.tag.clone()))
                            .collect(),
                        kind,
                        resources: with_defaults(&stage.resources, kind.needs(&params)),
                        params,
                        seed,
                        inputs: ins,
                        external,
                    },
                    assignment,
                ));
            }
        }
        if failed {
            continue;
        }
        let mut indices = Vec::with_capacity(list.len());
        for (planned, assignment) in list {
            indices.push(stages.len());
            by_name.insert(planned.name.clone(), stages.len());
            stages.push(planned);
            assignments.push(assignment);
        }
        axis_names.insert(name, all_axes.keys().cloned().collect());
        instances_of.insert(name, indices);
    }
    if !errors.is_empty() {
        return Err(Diagnostics(errors));
    }

    let mut graph = DiGraph::new();
    let nodes: Vec<NodeIndex> = (0..stages.len()).map(|r| graph.add_node(r)).collect();
    for (i, s) in stages.iter().enumerate() {
        for (port, input) in &s.inputs {
            for source in input.sources() {
                graph.add_edge(nodes[source.stage], nodes[i], port.clone());
            }
        }
    }

    let outputs = plan_outputs(doc, &stages, &instances_of, &mut errors);
    if !errors.is_empty() {
        return Err(Diagnostics(errors));
    }
    Ok(Plan { name: spec.name.clone(), origin: doc.origin.clone(), stages, outputs, graph })
}

/// A `resources:` block with the kind's defaults filled in where it says nothing.
fn with_defaults(
    written: &crate::spec::Resources,
    needs: crate::stage::Needs,
) -> crate::spec::Resources {
    let mut r = written.clone();
    r.cpus = r.cpus.or(Some(needs.cpus));
    r.gpus = r.gpus.or((needs.gpus > 0).then_some(needs.gpus));
    r
}

/// The stage's own axes, with `--set STAGE.matrix…` applied.
fn stage_axes(doc: &Document, name: &str, overrides: &[Override]) -> Result<Vec<Axis>, Diagnostic> {
    let stage = &doc.spec.stages[name];
    let mut matrix = stage.matrix.clone();
    let mut from_set: Option<&Override> = None;
    for o in overrides.iter().filter(|o| o.stage == name && o.path[0] == "matrix") {
        let mut holder = serde_json::Map::new();
        if let Some(m) = matrix.take() {
            holder.insert("matrix".to_string(), m);
        }
        o.apply(&mut holder)?;
        matrix = holder.remove("matrix");
        from_set = Some(o);
    }
    let Some(matrix) = matrix.filter(|m| !m.is_null()) else { return Ok(Vec::new()) };
    let order = doc.positions.keys_in_order(&["stages", name, "matrix"]);
    matrix::parse_axes(&matrix, &order).map_err(|e| {
        let message = format!("stage `{name}`: {}", e.message);
        if let Some(o) = from_set {
            return Diagnostic::plain(ORIGIN, format!("`--set {}`: {message}", o.raw));
        }
        let mut at = vec!["stages", name, "matrix"];
        at.extend(e.path.iter().map(String::as_str));
        if e.at_key {
            doc.at_key(&at, message)
        } else {
            doc.at_value(&at, message)
        }
    })
}

/// The axis choices a stage inherits from the expanded stages whose outputs it takes one by
/// one (every combination of its producers' instances, in the first such producer's order),
/// checked for agreement and against the stage's own axes.
#[allow(clippy::too_many_arguments)]
fn inherited(
    doc: &Document,
    name: &str,
    links: &BTreeMap<String, Link>,
    axis_names: &BTreeMap<&str, BTreeSet<String>>,
    instances_of: &BTreeMap<&str, Vec<usize>>,
    assignments: &[Assignment],
    own: &[Axis],
) -> Result<Vec<Assignment>, Diagnostic> {
    let mut first: Option<(&String, &Link)> = None;
    for (port, link) in links {
        let axes = &axis_names[link.from.as_str()];
        if link.gather {
            if axes.is_empty() {
                return Err(doc.at_value(
                    &["stages", name, "inputs", port],
                    format!(
                        "`{}.{}[*]` gathers the instances of `{}`, but that stage is not \
                         expanded (it has no `matrix:` and follows no expanded stage); write \
                         `{}.{}`",
                        link.from, link.port, link.from, link.from, link.port
                    ),
                ));
            }
            continue;
        }
        if axes.is_empty() {
            continue;
        }
        match first {
            None => first = Some((port, link)),
            Some((p0, l0)) => {
                let a0 = &axis_names[l0.from.as_str()];
                if a0 != axes {
                    let show =
                        |a: &BTreeSet<String>| a.iter().cloned().collect::<Vec<_>>().join(", ");
                    return Err(doc.at_value(
                        &["stages", name, "inputs", port],
                        format!(
                            "stage `{name}` pairs its inputs by axis values, but `{p0}` comes \
                             from `{}` (axes: {}) and `{port}` from `{}` (axes: {}); gather one \
                             of them with `[*]`, or give both stages the same axes",
                            l0.from,
                            show(a0),
                            link.from,
                            show(axes)
                        ),
                    ));
                }
            }
        }
    }
    let Some((_, link)) = first else { return Ok(vec![Assignment::new()]) };
    let inherited_axes = &axis_names[link.from.as_str()];
    for axis in own {
        if inherited_axes.contains(&axis.name) {
            return Err(doc.at_key(
                &["stages", name, "matrix", &axis.name],
                format!(
                    "stage `{name}` has an axis `{}` of its own and one from `{}`, whose \
                     instances it follows: two axes of one name; rename this one",
                    axis.name, link.from
                ),
            ));
        }
    }
    Ok(instances_of[link.from.as_str()].iter().map(|&i| assignments[i].clone()).collect())
}

/// The instances of a gathered input, ordered by their axis values (axes in name order), so
/// that the order does not depend on the order in the file.
fn gather_order(stages: &[PlannedStage<'_>], sources: &[usize]) -> Vec<usize> {
    let mut v = sources.to_vec();
    v.sort_by(|&a, &b| {
        let (x, y) = (&stages[a].axis_values, &stages[b].axis_values);
        x.iter()
            .zip(y.iter())
            .map(|((_, p), (_, q))| matrix::compare_tags(p, q))
            .find(|o| o.is_ne())
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    v
}

/// The overrides of stage `name`, with their instance selectors resolved against its axes
/// (`all_axes`: axis → labels). A label may hold dots (`lr=0.001`): the longest label of the
/// axis that the text continues with is taken.
fn target_overrides<'o>(
    name: &str,
    overrides: &'o [Override],
    all_axes: &BTreeMap<String, Vec<String>>,
) -> Result<Vec<Targeted<'o>>, Diagnostic> {
    let mut out = Vec::new();
    for o in overrides {
        if o.path[0] == "matrix" {
            continue;
        }
        if o.stage == name {
            out.push(Targeted { o, filter: BTreeMap::new(), path: o.path.clone() });
            continue;
        }
        let Some(rest) = o.stage.strip_prefix(name).and_then(|r| r.strip_prefix('@')) else {
            continue;
        };
        let text = format!("{rest}.{}", o.path.join("."));
        let (filter, path) = parse_selector(name, &text, all_axes)
            .map_err(|m| Diagnostic::plain(ORIGIN, format!("`--set {}`: {m}", o.raw)))?;
        out.push(Targeted { o, filter, path });
    }
    Ok(out)
}

type Selected = (BTreeMap<String, String>, Vec<String>);

fn parse_selector(
    name: &str,
    text: &str,
    all_axes: &BTreeMap<String, Vec<String>>,
) -> Result<Selected, String> {
    let mut filter = BTreeMap::new();
    let mut rest = text;
    loop {
        let Some((axis, after)) = rest.split_once('=') else {
            return Err(format!("write the instance as `{name}@axis=value`"));
        };
        let Some(labels) = all_axes.get(axis) else {
            let names: Vec<&str> = all_axes.keys().map(String::as_str).collect();
            return Err(format!("stage `{name}` has no axis `{axis}`{}", axis_hint(axis, &names)));
        };
        let label = labels
            .iter()
            .filter(|l| {
                after
                    .strip_prefix(l.as_str())
                    .is_some_and(|r| r.starts_with('.') || r.starts_with(','))
            })
            .max_by_key(|l| l.len());
        let Some(label) = label else {
            return Err(format!(
                "axis `{axis}` of stage `{name}` has no value `{}` (its values: {})",
                after.split(['.', ',']).next().unwrap_or(""),
                labels.join(", ")
            ));
        };
        filter.insert(axis.to_string(), label.clone());
        let r = &after[label.len()..];
        if let Some(r) = r.strip_prefix(',') {
            rest = r;
            continue;
        }
        let path: Vec<String> = r[1..].split('.').map(str::to_string).collect();
        if path.iter().any(String::is_empty) {
            return Err("name a parameter after the instance".to_string());
        }
        return Ok((filter, path));
    }
}

/// `outputs:`: one file per entry, per instance with `{axis}` in the path, or one gathered table.
fn plan_outputs(
    doc: &Document,
    stages: &[PlannedStage<'_>],
    instances_of: &BTreeMap<&str, Vec<usize>>,
    errors: &mut Vec<Diagnostic>,
) -> Vec<PlannedOutput> {
    let mut outputs = Vec::new();
    for (reference, path) in &doc.spec.outputs {
        let here = ["outputs", reference.as_str()];
        let (body, gather) = match reference.trim().strip_suffix("[*]") {
            Some(b) => (b, true),
            None => (reference.trim(), false),
        };
        let found = body.rsplit_once('.').and_then(|(s, p)| {
            let base = s.split('@').next().unwrap_or(s);
            let all = instances_of.get(base)?;
            let picked: Vec<usize> = if s == base {
                all.clone()
            } else {
                all.iter().copied().filter(|&i| stages[i].name == s).collect()
            };
            Some((picked, s, base, p))
        });
        let Some((picked, s, base, port)) = found else {
            errors.push(doc.at_key(
                &here,
                format!(
                    "output `{reference}` must name `stage.port` of a stage in the pipeline{}",
                    did_you_mean(suggest(
                        reference.split(['.', '@']).next().unwrap_or(""),
                        instances_of.keys().copied()
                    ))
                ),
            ));
            continue;
        };
        if picked.is_empty() {
            let names: Vec<&str> =
                instances_of[base].iter().map(|&i| stages[i].name.as_str()).collect();
            errors.push(doc.at_key(
                &here,
                format!(
                    "output `{reference}`: stage `{base}` has no instance `{s}`{}",
                    did_you_mean(suggest(s, names.iter().copied()))
                ),
            ));
            continue;
        }
        let first = &stages[picked[0]];
        let Some(ty) = first.kind.outputs().iter().find(|p| p.name == port).map(|p| p.ty) else {
            let names: Vec<&str> = first.kind.outputs().iter().map(|p| p.name).collect();
            errors.push(doc.at_key(
                &here,
                format!(
                    "stage `{base}` has no output port `{port}`{}",
                    did_you_mean(suggest(port, names.iter().copied()))
                ),
            ));
            continue;
        };
        if path.trim().is_empty() {
            errors.push(doc.at_value(&here, format!("output `{reference}` needs a path")));
            continue;
        }
        let axes: Vec<&String> = first.axes.keys().collect();
        let named = placeholders(path);
        if let Some(unknown) = named.iter().find(|n| !first.axes.contains_key(*n) || gather) {
            let message = if gather {
                format!("output `{reference}` gathers every instance into one table: its path cannot name `{{{unknown}}}`")
            } else if axes.is_empty() {
                format!("output path names `{{{unknown}}}`, but stage `{base}` is not expanded")
            } else {
                format!(
                    "output path names `{{{unknown}}}`, which is not an axis of stage `{base}`{}",
                    did_you_mean(suggest(unknown, axes.iter().map(|a| a.as_str())))
                )
            };
            errors.push(doc.at_value(&here, message));
            continue;
        }
        if gather {
            if axes.is_empty() {
                errors.push(doc.at_key(
                    &here,
                    format!("`[*]` gathers the instances of `{base}`, but that stage is not expanded; write `{base}.{port}`"),
                ));
                continue;
            }
            if ty.form != Form::Table {
                errors.push(doc.at_key(
                    &here,
                    format!("`[*]` gathers tables, but `{base}.{port}` is {}", describe(&ty)),
                ));
                continue;
            }
            outputs.push(PlannedOutput {
                from: gather_order(stages, &picked),
                gather: true,
                port: port.to_string(),
                ty,
                path: PathBuf::from(path),
            });
            continue;
        }
        if picked.len() > 1 {
            let missing: Vec<String> =
                axes.iter().filter(|a| !named.contains(a)).map(|a| format!("`{{{a}}}`")).collect();
            if !missing.is_empty() {
                errors.push(doc.at_value(
                    &here,
                    format!(
                        "stage `{base}` has {} instances: write {} into the path to give each \
                         its own file, or gather them into one table with `{base}.{port}[*]`",
                        picked.len(),
                        missing.join(" and ")
                    ),
                ));
                continue;
            }
        }
        for i in picked {
            let mut p = path.clone();
            for (axis, label) in &stages[i].axes {
                p = p.replace(&format!("{{{axis}}}"), label);
            }
            outputs.push(PlannedOutput {
                from: vec![i],
                gather: false,
                port: port.to_string(),
                ty,
                path: PathBuf::from(p),
            });
        }
    }
    outputs
}

/// The `{name}` placeholders of an output path (names of letters, digits, `_` and `-`).
fn placeholders(path: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = path;
    while let Some(start) = rest.find('{') {
        let after = &rest[start + 1..];
        match after.find('}') {
            Some(end) if valid_name(&after[..end]) => {
                out.push(after[..end].to_string());
                rest = &after[end + 1..];
            }
            _ => rest = after,
        }
    }
    out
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

/// The stages (positions in file order) in an order where every stage comes after the stages
/// it reads, and otherwise as early as the file has it: the depth-first post-order of the
/// reading graph (petgraph's topological sort of the reversed graph, reversed), visiting
/// stages and each stage's inputs in file order. A cycle comes back as its path of positions,
/// starting at its stage first in the file.
fn stage_order(
    order: &[String],
    inputs: &BTreeMap<&str, BTreeMap<String, Link>>,
) -> Result<Vec<usize>, Vec<usize>> {
    let position: BTreeMap<&str, usize> =
        order.iter().enumerate().map(|(i, n)| (n.as_str(), i)).collect();
    // Edges run from a consumer to what it reads. petgraph walks a node's edges newest first
    // and explores the last one pushed first, so adding each stage's inputs in file order
    // visits them in file order.
    let mut graph: DiGraph<usize, ()> = DiGraph::new();
    let nodes: Vec<NodeIndex> = (0..order.len()).map(|i| graph.add_node(i)).collect();
    for (name, links) in inputs {
        let deps: BTreeSet<usize> = links.values().map(|l| position[l.from.as_str()]).collect();
        for d in deps {
            graph.add_edge(nodes[position[name]], nodes[d], ());
        }
    }
    match petgraph::algo::toposort(&graph, None) {
        Ok(sorted) => Ok(sorted.into_iter().rev().map(|n| graph[n]).collect()),
        Err(_) => {
            // The strongly connected component first in the file is a cycle; walk it.
            let mut components: Vec<Vec<usize>> = petgraph::algo::tarjan_scc(&graph)
                .into_iter()
                .filter(|c| c.len() > 1)
                .map(|c| {
                    let mut c: Vec<usize> = c.into_iter().map(|n| graph[n]).collect();
                    c.sort_unstable();
                    c
                })
                .collect();
            components.sort();
            let cycle = components.first().cloned().unwrap_or_default();
            Err(walk_cycle(&cycle, &graph, &nodes))
        }
    }
}

/// A path through the stages of one cycle (sorted positions) in reading order, from its
/// first stage: from each stage, on to the first stage of the cycle that reads it.
fn walk_cycle(cycle: &[usize], graph: &DiGraph<usize, ()>, nodes: &[NodeIndex]) -> Vec<usize> {
    let Some(&start) = cycle.first() else { return Vec::new() };
    let mut path = vec![start];
    let mut seen = BTreeMap::from([(start, 0usize)]);
    let mut here = start;
    loop {
        let readers = graph.neighbors_directed(nodes[here], petgraph::Direction::Incoming);
        let Some(next) = readers.map(|n| graph[n]).filter(|c| cycle.contains(c)).min() else {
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

/// Build the `with:` object of instance `instance` of stage `name` with its overrides and
/// matrix values, and resolve it through the kind.
fn resolve_params(
    doc: &Document,
    name: &str,
    instance: &str,
    kind: &dyn Stage,
    with: Option<&Value>,
    mine: &[&Targeted<'_>],
    assignment: &Assignment,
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
    for t in mine {
        let known: Vec<&str> = defaults
            .as_object()
            .map(|m| m.keys().map(String::as_str).collect())
            .unwrap_or_default();
        if !known.contains(&t.path[0].as_str()) {
            return Err(Diagnostic::plain(
                ORIGIN,
                format!(
                    "`--set {}`: stage `{name}` (kind `{}`) has no parameter `{}`{}",
                    t.o.raw,
                    kind.kind(),
                    t.path[0],
                    did_you_mean(suggest(&t.path[0], known))
                ),
            ));
        }
        t.o.apply_at(&t.path, &mut raw)?;
    }
    let raw = Value::Object(raw);
    let raw = if matrix::mentions_matrix(&raw) {
        matrix::substitute(&raw, assignment).map_err(|e| {
            let message = format!("stage `{name}`: {}", e.message);
            if let Some(t) = mine.iter().find(|t| e.path.starts_with(&t.path)) {
                return Diagnostic::plain(ORIGIN, format!("`--set {}`: {message}", t.o.raw));
            }
            let mut at: Vec<&str> = vec!["stages", name, "with"];
            at.extend(e.path.iter().map(String::as_str));
            doc.at_value(&at, message)
        })?
    } else {
        raw
    };
    kind.resolve(&raw).map_err(|e| {
        let path = failing_path(kind, &raw, &e);
        let dotted = path.join(".");
        let unknown = e.message.starts_with("unknown field");
        let message = if unknown {
            let improved = improve(&e.message);
            let hint = improved.strip_prefix(e.message.as_str()).unwrap_or("");
            format!(
                "stage `{instance}` (kind `{}`): unknown parameter `{dotted}`{hint}",
                kind.kind()
            )
        } else if dotted.is_empty() {
            format!("stage `{instance}` (kind `{}`): {}", kind.kind(), e.message)
        } else {
            format!(
                "stage `{instance}` (kind `{}`): parameter `{dotted}`: {}",
                kind.kind(),
                strip_param_prefix(&e.message)
            )
        };
        if let Some(t) = mine.iter().find(|t| !path.is_empty() && path.starts_with(&t.path)) {
            return Diagnostic::plain(ORIGIN, format!("`--set {}`: {message}", t.o.raw));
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

/// `raw` resolved by `kind`, or the error with the dotted path of the failing parameter filled
/// in (see [`failing_path`]): for callers outside a pipeline file, such as `pipeline exec`.
pub fn resolve_with_path(kind: &dyn Stage, raw: &Value) -> Result<Value, ParamError> {
    kind.resolve(raw).map_err(|e| {
        let path = failing_path(kind, raw, &e).join(".");
        ParamError::new(path, strip_param_prefix(&e.message).to_string())
    })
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
