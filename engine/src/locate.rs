//! Where each key and value of a YAML document sits, so that errors found after parsing (an
//! unknown kind, an out-of-range parameter, a missing stage) can point at a line and column.
//!
//! serde_yaml keeps no positions once a document is deserialized, so the text is read a second
//! time with yaml-rust2's event parser, which marks every event. The same pass refuses
//! duplicate mapping keys anywhere in the document (serde_yaml overwrites them silently when
//! it fills a map), pointing at the second occurrence, and merge keys (`<<`), which serde_yaml
//! does not apply.

use std::collections::BTreeMap;

use yaml_rust2::parser::{Event, MarkedEventReceiver, Parser};
use yaml_rust2::scanner::{Marker, TScalarStyle};

use crate::diag::Span;

/// The positions of one document's keys and scalar values, by path from the root.
#[derive(Clone, Debug, Default)]
pub struct Positions {
    entries: BTreeMap<Vec<String>, Position>,
}

/// Where one mapping entry or sequence item sits.
#[derive(Clone, Copy, Debug, Default)]
pub struct Position {
    /// The key's position (for mapping entries).
    pub key: Option<Span>,
    /// The value's position (for scalars and flow collections).
    pub value: Option<Span>,
}

/// A problem found while indexing: a syntax error or a duplicate key.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct IndexError {
    pub span: Span,
    pub message: String,
}

impl Positions {
    /// Index `text`; fails on a YAML syntax error or a duplicate key.
    pub fn index(text: &str) -> Result<Self, IndexError> {
        let mut builder = Builder::default();
        let mut parser = Parser::new_from_str(text);
        if let Err(e) = parser.load(&mut builder, false) {
            let m = e.marker();
            return Err(IndexError {
                span: Span { line: m.line().max(1), col: m.col() + 1, len: 1 },
                message: format!("invalid yaml: {}", e.info()),
            });
        }
        if let Some(error) = builder.error {
            return Err(error);
        }
        Ok(Self { entries: builder.entries })
    }

    /// The position of the entry at `path` (keys of nested mappings, or item indices).
    pub fn get(&self, path: &[&str]) -> Option<Position> {
        let path: Vec<String> = path.iter().map(|s| s.to_string()).collect();
        self.entries.get(&path).copied()
    }

    /// The best span for `path`: its value if it has one, else its key; walking up to the
    /// closest ancestor that is known.
    pub fn value_or_key(&self, path: &[&str]) -> Option<Span> {
        (0..=path.len()).rev().find_map(|n| {
            let p = self.get(&path[..n])?;
            p.value.or(p.key)
        })
    }

    /// The key's span for `path`, or the closest known ancestor's.
    pub fn key_or_parent(&self, path: &[&str]) -> Option<Span> {
        (0..=path.len()).rev().find_map(|n| {
            let p = self.get(&path[..n])?;
            p.key.or(p.value)
        })
    }

    /// The keys of the mapping at `path`, in file order (by line).
    pub fn keys_in_order(&self, path: &[&str]) -> Vec<String> {
        let mut keys: Vec<(Span, String)> = self
            .entries
            .iter()
            .filter(|(p, _)| p.len() == path.len() + 1 && p.iter().zip(path).all(|(a, b)| a == b))
            .filter_map(|(p, pos)| Some((pos.key?, p.last()?.clone())))
            .collect();
        keys.sort();
        keys.into_iter().map(|(_, k)| k).collect()
    }
}

enum Frame {
    Mapping {
        path: Vec<String>,
        key: Option<(String, Span)>,
        seen: BTreeMap<String, Span>,
    },
    Sequence {
        path: Vec<String>,
        index: usize,
    },
    /// A complex (non-scalar) mapping key: its contents are not indexed.
    ComplexKey {
        depth: usize,
    },
}

#[derive(Default)]
struct Builder {
    stack: Vec<Frame>,
    entries: BTreeMap<Vec<String>, Position>,
    error: Option<IndexError>,
}

fn span_of(mark: Marker, len: usize) -> Span {
    Span { line: mark.line().max(1), col: mark.col() + 1, len: len.max(1) }
}

impl Builder {
    /// The path of the value that starts now, and record its key position; `None` when the
    /// current position is a mapping key (the caller handles that) or inside a complex key.
    fn value_path(&mut self) -> Option<(Vec<String>, Option<Span>)> {
        match self.stack.last_mut() {
            None => Some((Vec::new(), None)),
            Some(Frame::Mapping { path, key, .. }) => {
                let (k, span) = key.take()?;
                let mut p = path.clone();
                p.push(k);
                Some((p, Some(span)))
            }
            Some(Frame::Sequence { path, index }) => {
                let mut p = path.clone();
                p.push(index.to_string());
                *index += 1;
                Some((p, None))
            }
            Some(Frame::ComplexKey { .. }) => None,
        }
    }

    fn expecting_key(&self) -> bool {
        matches!(self.stack.last(), Some(Frame::Mapping { key: None, .. }))
    }

    fn record(&mut self, path: Vec<String>, key: Option<Span>, value: Option<Span>) {
        self.entries.insert(path, Position { key, value });
    }

    fn scalar(&mut self, text: &str, style: TScalarStyle, mark: Marker) {
        let quotes = matches!(style, TScalarStyle::SingleQuoted | TScalarStyle::DoubleQuoted);
        let len = text.chars().count() + if quotes { 2 } else { 0 };
        let span = span_of(mark, len);
        if self.expecting_key() {
            if let Some(Frame::Mapping { path, key, seen }) = self.stack.last_mut() {
                if text == "<<" && style == TScalarStyle::Plain {
                    // serde_yaml 0.9 reads `<<` as an ordinary key, which would surface later
                    // as a puzzling unknown parameter `<<.name`.
                    self.error.get_or_insert(IndexError {
                        span,
                        message: "YAML merge keys (`<<: *name`) are not supported: write the \
                                  keys out, or reuse a whole mapping with an alias (`with: *name`)"
                            .to_string(),
                    });
                }
                if let Some(first) = seen.get(text) {
                    let where_ = if path.is_empty() {
                        String::new()
                    } else {
                        format!(" in `{}`", path.join("."))
                    };
                    self.error.get_or_insert(IndexError {
                        span,
                        message: format!(
                            "duplicate key `{text}`{where_} (first written at line {})",
                            first.line
                        ),
                    });
                }
                seen.insert(text.to_string(), span);
                *key = Some((text.to_string(), span));
            }
            return;
        }
        if let Some((path, key)) = self.value_path() {
            self.record(path, key, Some(span));
        }
    }

    fn open(&mut self, mapping: bool, mark: Marker) {
        if let Some(Frame::ComplexKey { depth }) = self.stack.last_mut() {
            *depth += 1;
            return;
        }
        if self.expecting_key() {
            self.stack.push(Frame::ComplexKey { depth: 1 });
            return;
        }
        let Some((path, key)) = self.value_path() else { return };
        // A block collection's start mark is not where its text starts; only flow
        // collections (whose mark is at the bracket) get a value span.
        let value = key.is_none().then(|| span_of(mark, 1));
        self.record(path.clone(), key, value);
        self.stack.push(if mapping {
            Frame::Mapping { path, key: None, seen: BTreeMap::new() }
        } else {
            Frame::Sequence { path, index: 0 }
        });
    }

    fn close(&mut self) {
        if let Some(Frame::ComplexKey { depth }) = self.stack.last_mut() {
            *depth -= 1;
            if *depth == 0 {
                self.stack.pop();
                if let Some(Frame::Mapping { key, .. }) = self.stack.last_mut() {
                    *key = Some(("?".to_string(), Span { line: 1, col: 1, len: 1 }));
                }
            }
            return;
        }
        self.stack.pop();
    }
}

impl MarkedEventReceiver for Builder {
    fn on_event(&mut self, ev: Event, mark: Marker) {
        match ev {
            Event::Scalar(text, style, _, _) => self.scalar(&text, style, mark),
            Event::Alias(_) => self.scalar("*", TScalarStyle::Plain, mark),
            Event::MappingStart(..) => self.open(true, mark),
            Event::SequenceStart(..) => self.open(false, mark),
            Event::MappingEnd | Event::SequenceEnd => self.close(),
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "name: x\nstages:\n  a:\n    kind: constant\n    with: { value: 3, nested: [1, 2] }\n  b:\n    kind: 'add'\n";

    #[test]
    fn finds_keys_and_values() {
        let p = Positions::index(TEXT).unwrap();
        let kind = p.get(&["stages", "a", "kind"]).unwrap();
        assert_eq!(kind.key, Some(Span { line: 4, col: 5, len: 4 }));
        assert_eq!(kind.value, Some(Span { line: 4, col: 11, len: 8 }));
        let value = p.get(&["stages", "a", "with", "value"]).unwrap();
        assert_eq!(value.value, Some(Span { line: 5, col: 20, len: 1 }));
        let quoted = p.get(&["stages", "b", "kind"]).unwrap();
        assert_eq!(quoted.value, Some(Span { line: 7, col: 11, len: 5 }));
        assert_eq!(p.get(&["stages", "a", "with", "nested", "1"]).unwrap().value.unwrap().col, 35);
        assert_eq!(p.keys_in_order(&["stages"]), vec!["a", "b"]);
    }

    #[test]
    fn refuses_duplicate_keys_at_the_second() {
        let e = Positions::index("name: x\nstages:\n  a: 1\n  a: 2\n").unwrap_err();
        assert_eq!(e.span.line, 4);
        assert_eq!(e.message, "duplicate key `a` in `stages` (first written at line 3)");
    }

    #[test]
    fn refuses_merge_keys_but_not_a_quoted_key_of_that_name() {
        let text = "x: &a { k: 1 }\ny:\n  <<: *a\n  j: 2\n";
        let e = Positions::index(text).unwrap_err();
        assert_eq!(e.span, Span { line: 3, col: 3, len: 2 });
        assert!(e.message.starts_with("YAML merge keys"), "{}", e.message);
        assert!(Positions::index("y:\n  '<<': 1\n").is_ok());
    }

    #[test]
    fn reports_syntax_errors_with_a_position() {
        let e = Positions::index("name: x\nstages: [1\n").unwrap_err();
        assert!(e.message.starts_with("invalid yaml"), "{}", e.message);
        assert_eq!(e.span.line, 3);
    }
}
