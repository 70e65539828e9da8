//! Reading a pipeline file: text → [`PipelineSpec`] (serde_yaml) plus the [`Positions`] of
//! its keys, with every failure turned into a [`Diagnostic`] that names the file, line and
//! column.

use std::path::Path;

use crate::diag::{did_you_mean, suggest, Diagnostic, Diagnostics, Span};
use crate::locate::Positions;
use crate::spec::PipelineSpec;

/// A parsed pipeline file, not yet validated.
#[derive(Clone, Debug)]
pub struct Document {
    /// The path as the user wrote it (used in messages).
    pub origin: String,
    pub text: String,
    pub spec: PipelineSpec,
    pub positions: Positions,
}

impl Document {
    /// A diagnostic at the value (or else the key) of `path`.
    pub fn at_value(&self, path: &[&str], message: impl Into<String>) -> Diagnostic {
        self.diag(self.positions.value_or_key(path), message)
    }

    /// A diagnostic at the key of `path`.
    pub fn at_key(&self, path: &[&str], message: impl Into<String>) -> Diagnostic {
        self.diag(self.positions.key_or_parent(path), message)
    }

    fn diag(&self, span: Option<Span>, message: impl Into<String>) -> Diagnostic {
        match span {
            Some(span) => Diagnostic::at(&self.origin, &self.text, span, message),
            None => Diagnostic::plain(&self.origin, message),
        }
    }

    /// Stage names in the order the file writes them.
    pub fn stage_order(&self) -> Vec<String> {
        let mut order = self.positions.keys_in_order(&["stages"]);
        for name in self.spec.stages.keys() {
            if !order.contains(name) {
                order.push(name.clone());
            }
        }
        order.retain(|n| self.spec.stages.contains_key(n));
        order
    }
}

/// Read and parse the pipeline file at `path`.
pub fn load_file(path: &Path) -> Result<Document, Diagnostics> {
    let origin = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| {
        Diagnostic::plain(&origin, format!("cannot read pipeline file `{origin}`: {e}"))
    })?;
    let text = String::from_utf8(bytes).map_err(|e| {
        Diagnostic::plain(&origin, format!("pipeline file `{origin}` is not utf-8: {e}"))
    })?;
    load_str(&origin, &text)
}

/// Parse pipeline `text`; `origin` names it in messages.
pub fn load_str(origin: &str, text: &str) -> Result<Document, Diagnostics> {
    let positions =
        Positions::index(text).map_err(|e| Diagnostic::at(origin, text, e.span, e.message))?;
    let spec: PipelineSpec =
        serde_yaml::from_str(text).map_err(|e| serde_diagnostic(origin, text, &e))?;
    Ok(Document { origin: origin.to_string(), text: text.to_string(), spec, positions })
}

fn serde_diagnostic(origin: &str, text: &str, e: &serde_yaml::Error) -> Diagnostic {
    let message = improve(&strip_location(&e.to_string()));
    match e.location() {
        Some(l) => {
            Diagnostic::at(origin, text, Span { line: l.line(), col: l.column(), len: 1 }, message)
        }
        None => Diagnostic::plain(origin, message),
    }
}

/// serde_yaml appends " at line L column C"; the diagnostic shows the position itself.
fn strip_location(message: &str) -> String {
    match message.rfind(" at line ") {
        Some(i) if message[i..].contains(" column ") => message[..i].to_string(),
        _ => message.to_string(),
    }
}

/// Adds a suggestion to serde's "unknown field `x`, expected one of `a`, `b`".
/// serde's message with a "did you mean" suggestion added for an unknown field.
pub fn improve_message(message: &str) -> String {
    improve(message)
}

pub(crate) fn improve(message: &str) -> String {
    let Some(rest) = message.split("unknown field `").nth(1) else { return message.to_string() };
    let Some(field) = rest.split('`').next() else { return message.to_string() };
    let expected: Vec<&str> = rest
        .split('`')
        .skip(1)
        .collect::<Vec<_>>()
        .chunks(2)
        .filter_map(|c| c.get(1).copied())
        .collect();
    format!("{message}{}", did_you_mean(suggest(field, expected)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_pipeline() {
        let d = load_str("p.yaml", "name: p\nseed: 3\nstages:\n  b: { kind: k }\n  a:\n    kind: k\n    inputs: { x: b.out }\n").unwrap();
        assert_eq!(d.spec.seed, Some(3));
        assert_eq!(d.stage_order(), vec!["b", "a"]);
        assert_eq!(d.spec.stages["a"].inputs["x"], "b.out");
    }

    #[test]
    fn unknown_top_level_keys_get_a_suggestion_and_a_position() {
        let e = load_str("p.yaml", "name: p\nstagse: {}\n").unwrap_err();
        let d = &e.0[0];
        assert_eq!(d.span.map(|s| (s.line, s.col)), Some((2, 1)));
        assert!(d.message.contains("did you mean `stages`?"), "{}", d.message);
    }

    #[test]
    fn a_missing_file_is_named() {
        let e = load_file(Path::new("/nonexistent/p.yaml")).unwrap_err();
        assert!(e.0[0].message.starts_with("cannot read pipeline file `/nonexistent/p.yaml`"));
    }
}
