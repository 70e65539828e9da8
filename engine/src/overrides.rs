//! Command-line parameter overrides: `--set stage.param=value` for `run`, `status`, `check`
//! and `--set param=value` for `exec`. Nested parameters use more dots
//! (`pg.quality.kind=grasp`); the value is read as a YAML scalar or flow value, so `true`,
//! `0.5` and `[union, difference]` work. The stage part may name instances of an expanded
//! stage (`pg@seed=3.iterations=40`) and `STAGE.matrix.AXIS=[…]` replaces an axis; the planner
//! resolves both, since only it knows the axes.

use serde_json::Value;

use crate::diag::Diagnostic;

/// One `--set` as given on the command line.
#[derive(Clone, Debug, PartialEq)]
pub struct Override {
    /// The stage it applies to (empty for `exec`).
    pub stage: String,
    /// The parameter path inside `with`.
    pub path: Vec<String>,
    pub value: Value,
    /// The argument as written, for messages.
    pub raw: String,
}

/// The origin named by diagnostics about overrides.
pub const ORIGIN: &str = "--set";

impl Override {
    /// Parse `stage.param.sub=value`.
    pub fn parse(raw: &str) -> Result<Self, Diagnostic> {
        let (path, value) = Self::parse_assignment(raw)?;
        if path.len() < 2 {
            return Err(Diagnostic::plain(
                ORIGIN,
                format!("`--set {raw}` must name a stage and a parameter, as in `--set stage.param=value`"),
            ));
        }
        Ok(Self { stage: path[0].clone(), path: path[1..].to_vec(), value, raw: raw.to_string() })
    }

    /// Parse `param.sub=value` (for `exec`, where there is one stage).
    pub fn parse_unscoped(raw: &str) -> Result<Self, Diagnostic> {
        let (path, value) = Self::parse_assignment(raw)?;
        Ok(Self { stage: String::new(), path, value, raw: raw.to_string() })
    }

    fn parse_assignment(raw: &str) -> Result<(Vec<String>, Value), Diagnostic> {
        // An instance selector (`pg@seed=3.iterations=40`, `pg@lr=0.001.iterations=40`) holds
        // `=` itself: the assignment is then the first `=` after the first `.` behind the `@`.
        let split = match raw.find('@') {
            Some(at) if raw[..at].find(['.', '=']).is_none() => raw[at..]
                .find('.')
                .and_then(|dot| raw[at + dot..].find('=').map(|eq| at + dot + eq)),
            _ => raw.find('='),
        };
        let Some((lhs, rhs)) = split.map(|i| (&raw[..i], &raw[i + 1..])) else {
            return Err(Diagnostic::plain(
                ORIGIN,
                format!("`--set {raw}` has no `=`; write `--set name=value`"),
            ));
        };
        let path: Vec<String> = lhs.trim().split('.').map(str::to_string).collect();
        if path.iter().any(String::is_empty) {
            return Err(Diagnostic::plain(
                ORIGIN,
                format!("`--set {raw}`: `{lhs}` has an empty name between dots"),
            ));
        }
        let value: Value = if rhs.trim().is_empty() {
            Value::String(String::new())
        } else {
            serde_yaml::from_str(rhs).map_err(|e| {
                Diagnostic::plain(
                    ORIGIN,
                    format!("`--set {raw}`: the value is not a yaml scalar or flow value: {e}"),
                )
            })?
        };
        Ok((path, value))
    }

    /// Write the value into the `with` object `params`, creating nested mappings as needed.
    pub fn apply(&self, params: &mut serde_json::Map<String, Value>) -> Result<(), Diagnostic> {
        self.apply_at(&self.path, params)
    }

    /// Like [`Override::apply`], at `path` (the parameter path once an instance selector such as
    /// `pg@lr=0.001` has been told apart from it).
    pub fn apply_at(
        &self,
        path: &[String],
        params: &mut serde_json::Map<String, Value>,
    ) -> Result<(), Diagnostic> {
        let mut here = params;
        for (i, key) in path.iter().enumerate() {
            if i + 1 == path.len() {
                here.insert(key.clone(), self.value.clone());
                return Ok(());
            }
            let slot = here.entry(key.clone()).or_insert_with(|| Value::Object(Default::default()));
            match slot {
                Value::Object(map) => here = map,
                _ => {
                    return Err(Diagnostic::plain(
                        ORIGIN,
                        format!(
                            "`--set {}`: `{}` is not a mapping",
                            self.raw,
                            path[..=i].join(".")
                        ),
                    ))
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn check(raw: &str, stage: &str, path: &[&str], value: Value) {
        let o = Override::parse(raw).unwrap();
        assert_eq!(o.stage, stage);
        assert_eq!(o.path, path);
        assert_eq!(o.value, value);
    }

    #[test]
    fn values_are_yaml() {
        check("pg.iterations=800", "pg", &["iterations"], json!(800));
        check("pg.rate=0.5", "pg", &["rate"], json!(0.5));
        check("pg.on=true", "pg", &["on"], json!(true));
        check("p.ops=[union, difference]", "p", &["ops"], json!(["union", "difference"]));
        check("pg.quality.kind=grasp", "pg", &["quality", "kind"], json!("grasp"));
        check("a.b={x: 1}", "a", &["b"], json!({"x": 1}));
    }

    #[test]
    fn instance_selectors_keep_their_equals_signs() {
        check("pg@seed=3.iterations=40", "pg@seed=3", &["iterations"], json!(40));
        check("pg@a=1,b=x.title=a=b", "pg@a=1,b=x", &["title"], json!("a=b"));
        // A label with a dot: split at dots here, joined again by the planner.
        check("c@lr=0.25.rows=3", "c@lr=0", &["25", "rows"], json!(3));
        check("pg.title=x@y=z", "pg", &["title"], json!("x@y=z"));
    }

    #[test]
    fn malformed_overrides_are_refused() {
        assert!(Override::parse("pg").is_err());
        assert!(Override::parse("pg=3").is_err());
        assert!(Override::parse("pg..x=3").is_err());
        assert!(Override::parse("pg.x=[1").is_err());
    }

    #[test]
    fn apply_nests() {
        let mut m = serde_json::Map::new();
        Override::parse("s.a.b=1").unwrap().apply(&mut m).unwrap();
        assert_eq!(Value::Object(m.clone()), json!({"a": {"b": 1}}));
        m.insert("c".into(), json!(3));
        assert!(Override::parse("s.c.d=1").unwrap().apply(&mut m).is_err());
    }
}
