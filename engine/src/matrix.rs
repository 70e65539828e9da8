//! Sweeps: a stage's `matrix:` names axes, each a list of values, and the stage expands into one
//! *instance* per combination (`gan@seed=3,width=w4`). This module reads the axes, names the
//! values, and substitutes `${matrix.AXIS}` references in a stage's `with:` block;
//! [`crate::plan`] does the expansion along the graph (followers, gathers).
//!
//! Naming, fixed here because instance names are part of the command line and the cache's refs:
//! - an instance is `stage@axis=label,axis=label` with the axes in name order, so reordering the
//!   axes in the file renames nothing;
//! - a scalar value is labelled by its text (`3`, `0.001`, `true`, `w4`); a mapping by its
//!   `name:` key, or else by its position in the axis (`0`, `1`, …);
//! - a label holds letters, digits and `_ - . +`; two values of one axis may not share a label.
//!
//! The *tag* of a value is what a gathering stage sees in the axis column of the gathered table:
//! the value itself for scalars, the label for mappings.

use std::collections::BTreeMap;
use std::sync::Arc;

use serde_json::Value;

use crate::diag::{did_you_mean, suggest, IfEmpty};

/// One value of an axis.
#[derive(Clone, Debug, PartialEq)]
pub struct AxisValue {
    /// As written in the file.
    pub value: Value,
    /// Its name in instance names.
    pub label: String,
    /// What a gathered table's axis column holds for it.
    pub tag: Value,
}

/// A named axis of a stage's own `matrix:`.
#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    pub name: String,
    /// Where the values sit in the file: `index` is the value's position.
    pub values: Vec<AxisValue>,
}

/// An axis problem, with the path (below `stages.NAME.matrix`) that it is about.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AxisError {
    pub path: Vec<String>,
    pub message: String,
    /// Point at the key (true) or the value.
    pub at_key: bool,
}

impl AxisError {
    fn at(path: Vec<String>, message: String) -> Self {
        Self { path, message, at_key: false }
    }
}

/// Whether `label` may stand in an instance name.
pub fn valid_label(label: &str) -> bool {
    !label.is_empty()
        && label.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | '+'))
}

/// The axes of a `matrix:` block, in file order (`order` gives the key order as written).
pub fn parse_axes(matrix: &Value, order: &[String]) -> Result<Vec<Axis>, AxisError> {
    let Some(map) = matrix.as_object() else {
        return Err(AxisError::at(
            Vec::new(),
            "`matrix` must be a mapping of axis names to lists of values, as in \
             `matrix: { seed: [1, 2, 3] }`"
                .to_string(),
        ));
    };
    if map.is_empty() {
        return Err(AxisError::at(Vec::new(), "`matrix` has no axes".to_string()));
    }
    let mut names: Vec<&String> = order.iter().filter(|n| map.contains_key(*n)).collect();
    names.extend(map.keys().filter(|k| !order.contains(k)));
    let mut axes = Vec::new();
    for name in names {
        let here = vec![name.clone()];
        if !crate::plan::valid_name(name) {
            return Err(AxisError {
                path: here,
                message: format!("axis name `{name}` may hold only letters, digits, `_` and `-`"),
                at_key: true,
            });
        }
        let Some(items) = map[name].as_array() else {
            return Err(AxisError::at(
                here,
                format!("axis `{name}` must be a list of values, as in `{name}: [1, 2, 3]`"),
            ));
        };
        if items.is_empty() {
            return Err(AxisError::at(
                here,
                format!("axis `{name}` is empty: give it at least one value"),
            ));
        }
        let mut values: Vec<AxisValue> = Vec::with_capacity(items.len());
        for (i, v) in items.iter().enumerate() {
            let at = vec![name.clone(), i.to_string()];
            let value = label_value(name, i, v).map_err(|m| AxisError::at(at.clone(), m))?;
            if let Some(first) = values.iter().position(|o| o.value == *v) {
                return Err(AxisError::at(
                    at,
                    format!(
                        "axis `{name}` lists the value {} twice (at positions {first} and {i})",
                        brief(v)
                    ),
                ));
            }
            if let Some(first) = values.iter().find(|o| o.label == value.label) {
                return Err(AxisError::at(
                    at,
                    format!(
                        "values {} and {} of axis `{name}` both name instances `{name}={}`; \
                         make them distinct{}",
                        brief(&first.value),
                        brief(v),
                        value.label,
                        if v.is_object() { " with a `name:` key" } else { "" }
                    ),
                ));
            }
            values.push(value);
        }
        axes.push(Axis { name: name.clone(), values });
    }
    Ok(axes)
}

fn label_value(axis: &str, index: usize, v: &Value) -> Result<AxisValue, String> {
    let label = match v {
        Value::String(s) => s.clone(),
        Value::Number(n) => n.to_string(),
        Value::Bool(b) => b.to_string(),
        Value::Object(m) => match m.get("name") {
            Some(Value::String(s)) => s.clone(),
            Some(Value::Number(n)) => n.to_string(),
            Some(_) => {
                return Err(format!("the `name` of a value of axis `{axis}` must be a string"))
            }
            None => index.to_string(),
        },
        Value::Null => return Err(format!("axis `{axis}` has an empty value")),
        Value::Array(_) => {
            return Err(format!(
                "a value of axis `{axis}` is a list; write it as a mapping with a `name:` key \
                 (`{{name: a, values: [...]}}`) and use `${{matrix.{axis}.values}}`"
            ))
        }
    };
    if !valid_label(&label) {
        return Err(format!(
            "value {} of axis `{axis}` cannot name an instance (labels hold letters, digits and \
             `_ - . +`){}",
            brief(v),
            if v.is_object() {
                "; change its `name:`"
            } else {
                "; use a mapping with a `name:` key"
            }
        ));
    }
    let tag = if v.is_object() { Value::String(label.clone()) } else { v.clone() };
    Ok(AxisValue { value: v.clone(), label, tag })
}

/// A value in messages: short JSON.
fn brief(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 40 {
        format!("{}…", s.chars().take(40).collect::<String>())
    } else {
        s
    }
}

/// One instance's choice of a value per axis (own and inherited), by axis name.
pub type Assignment = BTreeMap<String, Arc<AxisValue>>;

/// `stage@a=x,b=y` (axes in name order), or `stage` without axes.
pub fn instance_name(stage: &str, assignment: &Assignment) -> String {
    if assignment.is_empty() {
        return stage.to_string();
    }
    let axes: Vec<String> = assignment.iter().map(|(k, v)| format!("{k}={}", v.label)).collect();
    format!("{stage}@{}", axes.join(","))
}

/// A problem with a `${matrix.…}` reference: the path inside `with` and the message.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SubstError {
    pub path: Vec<String>,
    pub message: String,
}

const OPEN: &str = "${matrix";

/// Replace every `${matrix.AXIS[.key…]}` in `with` by the instance's value. A string that is
/// exactly one reference becomes the value itself (any type); references inside a longer
/// string are replaced by the text of a scalar.
pub fn substitute(with: &Value, assignment: &Assignment) -> Result<Value, SubstError> {
    let mut path = Vec::new();
    walk(with, assignment, &mut path)
}

/// Whether `with` holds any `${matrix` reference.
pub fn mentions_matrix(with: &Value) -> bool {
    match with {
        Value::String(s) => s.contains(OPEN),
        Value::Array(a) => a.iter().any(mentions_matrix),
        Value::Object(m) => m.values().any(mentions_matrix),
        _ => false,
    }
}

fn walk(v: &Value, a: &Assignment, path: &mut Vec<String>) -> Result<Value, SubstError> {
    match v {
        Value::String(s) if s.contains(OPEN) => substitute_str(s, a, path),
        Value::Array(items) => {
            let mut out = Vec::with_capacity(items.len());
            for (i, item) in items.iter().enumerate() {
                path.push(i.to_string());
                out.push(walk(item, a, path)?);
                path.pop();
            }
            Ok(Value::Array(out))
        }
        Value::Object(m) => {
            let mut out = serde_json::Map::new();
            for (k, item) in m {
                path.push(k.clone());
                out.insert(k.clone(), walk(item, a, path)?);
                path.pop();
            }
            Ok(Value::Object(out))
        }
        other => Ok(other.clone()),
    }
}

fn substitute_str(s: &str, a: &Assignment, path: &[String]) -> Result<Value, SubstError> {
    let err = |message: String| SubstError { path: path.to_vec(), message };
    let mut text = String::new();
    let mut rest = s;
    let mut whole: Option<Value> = None;
    while let Some(start) = rest.find(OPEN) {
        let Some(len) = rest[start..].find('}') else {
            return Err(err(format!("`{s}` has an unclosed `${{matrix…`")));
        };
        let inner = &rest[start + 2..start + len];
        let value = lookup(inner, a).map_err(err)?;
        if start == 0 && len + 1 == rest.len() && text.is_empty() {
            whole = Some(value);
            rest = "";
            break;
        }
        text.push_str(&rest[..start]);
        match &value {
            Value::String(v) => text.push_str(v),
            Value::Number(n) => text.push_str(&n.to_string()),
            Value::Bool(b) => text.push_str(&b.to_string()),
            _ => {
                return Err(err(format!(
                    "`${{{inner}}}` is a list or mapping and cannot stand inside text; write it \
                     as the whole value"
                )))
            }
        }
        rest = &rest[start + len + 1..];
    }
    if let Some(v) = whole {
        return Ok(v);
    }
    text.push_str(rest);
    Ok(Value::String(text))
}

/// The value of `matrix.AXIS[.key…]`.
fn lookup(reference: &str, a: &Assignment) -> Result<Value, String> {
    let mut parts = reference.split('.');
    let _matrix = parts.next();
    let Some(axis) = parts.next().filter(|p| !p.is_empty()) else {
        return Err(format!("`${{{reference}}}` must name an axis, as in `${{matrix.seed}}`"));
    };
    let Some(value) = a.get(axis) else {
        if a.is_empty() {
            return Err(format!(
                "`${{{reference}}}` names axis `{axis}`, but the stage has no matrix axes \
                 (give it a `matrix:` or take an input from a stage that has one)"
            ));
        }
        let names: Vec<&str> = a.keys().map(String::as_str).collect();
        return Err(format!(
            "`${{{reference}}}` names axis `{axis}`, which the stage does not have{}",
            did_you_mean(suggest(axis, names.iter().copied()))
                .if_empty(|| format!(" (its axes: {})", names.join(", ")))
        ));
    };
    let mut here = &value.value;
    let mut walked = axis.to_string();
    for key in parts {
        let next = match here {
            Value::Object(m) => m.get(key),
            Value::Array(items) => key.parse::<usize>().ok().and_then(|i| items.get(i)),
            _ => None,
        };
        let Some(next) = next else {
            let hint = match here {
                Value::Object(m) => did_you_mean(suggest(key, m.keys().map(String::as_str))),
                _ => String::new(),
            };
            return Err(format!(
                "`${{{reference}}}`: the value `{}` of axis `{axis}` has no `{key}` under \
                 `{walked}`{hint}",
                value.label
            ));
        };
        walked.push('.');
        walked.push_str(key);
        here = next;
    }
    Ok(here.clone())
}

/// Every combination of the axes' values, the first axis varying slowest.
pub fn product(axes: &[Axis]) -> Vec<Assignment> {
    let mut out: Vec<Assignment> = vec![BTreeMap::new()];
    for axis in axes {
        let values: Vec<Arc<AxisValue>> = axis.values.iter().cloned().map(Arc::new).collect();
        out = out
            .into_iter()
            .flat_map(|a| {
                values.iter().map(move |v| {
                    let mut a = a.clone();
                    a.insert(axis.name.clone(), v.clone());
                    a
                })
            })
            .collect();
    }
    out
}

/// A total order over tags (numbers by value, then booleans, then strings), used to put the
/// members of a gathered input in an order that does not depend on the file's.
pub fn compare_tags(a: &Value, b: &Value) -> std::cmp::Ordering {
    fn rank(v: &Value) -> u8 {
        match v {
            Value::Number(_) => 0,
            Value::Bool(_) => 1,
            Value::String(_) => 2,
            _ => 3,
        }
    }
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap_or(0.0), y.as_f64().unwrap_or(0.0));
            x.total_cmp(&y)
        }
        (Value::Bool(x), Value::Bool(y)) => x.cmp(y),
        (Value::String(x), Value::String(y)) => x.cmp(y),
        _ => rank(a).cmp(&rank(b)).then_with(|| a.to_string().cmp(&b.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn axes(v: Value) -> Vec<Axis> {
        let order: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        parse_axes(&v, &order).unwrap()
    }

    fn err(v: Value) -> String {
        let order: Vec<String> =
            v.as_object().map(|m| m.keys().cloned().collect()).unwrap_or_default();
        parse_axes(&v, &order).unwrap_err().message
    }

    #[test]
    fn labels_name_scalars_by_text_and_mappings_by_name_or_position() {
        let a = axes(
            json!({"lr": [0.001, 1e-5], "on": [true], "w": [{"name": "w4", "g": [1]}, {"g": [2]}]}),
        );
        let labels: Vec<Vec<&str>> =
            a.iter().map(|x| x.values.iter().map(|v| v.label.as_str()).collect()).collect();
        assert_eq!(labels, vec![vec!["0.001", "0.00001"], vec!["true"], vec!["w4", "1"]]);
        assert_eq!(a[2].values[0].tag, json!("w4"));
        assert_eq!(a[0].values[0].tag, json!(0.001));
    }

    #[test]
    fn bad_axes_are_refused() {
        assert!(err(json!({"seed": []})).contains("is empty"));
        assert!(err(json!({"seed": [1, 2, 1]})).contains("lists the value 1 twice"));
        assert!(err(json!({"seed": [1, "1"]})).contains("both name instances `seed=1`"));
        assert!(err(json!({"s": ["a b"]})).contains("cannot name an instance"));
        assert!(err(json!({"s": 3})).contains("must be a list"));
        assert!(err(json!([1])).contains("must be a mapping"));
        assert!(err(json!({"s": [null]})).contains("empty value"));
    }

    #[test]
    fn the_product_varies_the_first_axis_slowest() {
        let a = axes(json!({"a": [1, 2], "b": ["x", "y"]}));
        let names: Vec<String> = product(&a).iter().map(|x| instance_name("s", x)).collect();
        assert_eq!(names, ["s@a=1,b=x", "s@a=1,b=y", "s@a=2,b=x", "s@a=2,b=y"]);
    }

    #[test]
    fn instance_names_sort_the_axes() {
        let a = axes(json!({"z": [1], "a": [2]}));
        assert_eq!(instance_name("s", &product(&a)[0]), "s@a=2,z=1");
    }

    #[test]
    fn substitution_replaces_whole_values_and_interpolates_text() {
        let a = axes(json!({"seed": [3], "width": [{"name": "w4", "g": [64, 32]}]}));
        let asg = &product(&a)[0];
        let with = json!({"g": "${matrix.width.g}", "first": "${matrix.width.g.1}", "title": "seed ${matrix.seed} (${matrix.width.name})", "n": 1});
        assert_eq!(
            substitute(&with, asg).unwrap(),
            json!({"g": [64, 32], "first": 32, "title": "seed 3 (w4)", "n": 1})
        );
        let e = substitute(&json!({"x": ["${matrix.sed}"]}), asg).unwrap_err();
        assert_eq!(e.path, ["x", "0"]);
        assert!(e.message.contains("did you mean `seed`?"), "{}", e.message);
        let e = substitute(&json!({"x": "${matrix.width.h}"}), asg).unwrap_err();
        assert!(e.message.contains("has no `h`"), "{}", e.message);
        let e = substitute(&json!({"x": "a ${matrix.width.g}"}), asg).unwrap_err();
        assert!(e.message.contains("cannot stand inside text"), "{}", e.message);
        let e = substitute(&json!({"x": "${matrix.seed}"}), &Assignment::new()).unwrap_err();
        assert!(e.message.contains("has no matrix axes"), "{}", e.message);
    }

    #[test]
    fn tags_order_numbers_numerically() {
        let mut v = vec![json!(10), json!(9), json!("b"), json!(true), json!(2.5)];
        v.sort_by(compare_tags);
        assert_eq!(v, vec![json!(2.5), json!(9), json!(10), json!(true), json!("b")]);
    }
}
