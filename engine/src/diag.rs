//! Diagnostics that point into a pipeline file: a message, the file, line and column, and the
//! line itself with a caret under the offending text (the way cargo and just show them).

use std::fmt;

/// A position in a source text: 1-based line and column (in characters), and the length of
/// the marked text (at least 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Span {
    pub line: usize,
    pub col: usize,
    pub len: usize,
}

/// One problem with a pipeline, found before anything runs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Diagnostic {
    /// Lowercase, no trailing period.
    pub message: String,
    /// The file as the user named it, or `--set` for a command-line override.
    pub origin: String,
    pub span: Option<Span>,
    /// The text of the marked line, shown under the message.
    pub source_line: Option<String>,
}

impl Diagnostic {
    /// A diagnostic without a position (an unreadable file, a bad `--set`).
    pub fn plain(origin: impl Into<String>, message: impl Into<String>) -> Self {
        Self { message: message.into(), origin: origin.into(), span: None, source_line: None }
    }

    /// A diagnostic at `span` of `text`.
    pub fn at(origin: &str, text: &str, span: Span, message: impl Into<String>) -> Self {
        let source_line = text.lines().nth(span.line.saturating_sub(1)).map(str::to_string);
        Self { message: message.into(), origin: origin.to_string(), span: Some(span), source_line }
    }
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.message)?;
        match self.span {
            None => write!(f, "\n --> {}", self.origin),
            Some(span) => {
                write!(f, "\n --> {}:{}:{}", self.origin, span.line, span.col)?;
                if let Some(line) = &self.source_line {
                    let number = span.line.to_string();
                    let pad = " ".repeat(number.len());
                    let lead: String = line
                        .chars()
                        .take(span.col.saturating_sub(1))
                        .map(|c| if c == '\t' { '\t' } else { ' ' })
                        .collect();
                    write!(
                        f,
                        "\n{pad} |\n{number} | {line}\n{pad} | {lead}{}",
                        "^".repeat(span.len.max(1))
                    )?;
                }
                Ok(())
            }
        }
    }
}

/// Every problem found in one pipeline (at least one).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub struct Diagnostics(pub Vec<Diagnostic>);

impl fmt::Display for Diagnostics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, d) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
                write!(f, "error: ")?;
            }
            write!(f, "{d}")?;
        }
        Ok(())
    }
}

impl From<Diagnostic> for Diagnostics {
    fn from(d: Diagnostic) -> Self {
        Self(vec![d])
    }
}

/// The name in `candidates` closest to `name` within edit distance 3, if any.
pub fn suggest<'a>(name: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    candidates
        .into_iter()
        .map(|c| (strsim::damerau_levenshtein(c, name), c))
        .filter(|(d, _)| *d <= 3)
        .min()
        .map(|(_, c)| c)
}

/// Text that falls back to another when empty (a missing "did you mean" becomes a list).
pub(crate) trait IfEmpty {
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

/// "; did you mean `x`?" or nothing.
pub fn did_you_mean(suggestion: Option<&str>) -> String {
    suggestion.map(|s| format!("; did you mean `{s}`?")).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_the_line_with_a_caret() {
        let text = "name: x\nstages:\n  a:\n    kind: voxelise\n";
        let d = Diagnostic::at(
            "p.yaml",
            text,
            Span { line: 4, col: 11, len: 8 },
            "unknown stage kind `voxelise`",
        );
        assert_eq!(
            d.to_string(),
            "unknown stage kind `voxelise`\n --> p.yaml:4:11\n  |\n4 |     kind: voxelise\n  |           ^^^^^^^^"
        );
    }

    #[test]
    fn suggests_within_distance_three() {
        assert_eq!(suggest("voxelise", ["voxelize", "remesh"]), Some("voxelize"));
        assert_eq!(suggest("zzzzzzzz", ["voxelize", "remesh"]), None);
    }
}
