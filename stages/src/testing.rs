//! Test-only stage kinds (behind the `test-stages` feature), small enough to exercise every
//! engine path from the integration tests: `constant` (a table of numbers), `add` (two inputs,
//! one optional), `sum` (a variadic input), `fail` (always fails), `sleep` (waits, then passes
//! its input through), `meet` (waits until a number of its kind meet, proving they run at once)
//! and `text` (a file artifact).

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use arrow::array::{Array, Float64Array};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use engine::{
    Artifact, ArtifactType, Context, Form, Outputs, ParamError, Port, StageError, StageKind,
};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A table with one `value: float64` column; schema metadata `label`.
pub const NUMBER: ArtifactType = ArtifactType { name: "number", form: Form::Table, version: 1 };
/// A UTF-8 text file.
pub const TEXT: ArtifactType =
    ArtifactType { name: "text", form: Form::File { extension: "txt" }, version: 1 };

fn number_table(values: Vec<f64>, label: &str) -> Result<Artifact, StageError> {
    let schema = Schema::new(vec![Field::new("value", DataType::Float64, false)])
        .with_metadata(std::collections::HashMap::from([("label".to_string(), label.to_string())]));
    RecordBatch::try_new(Arc::new(schema), vec![Arc::new(Float64Array::from(values))])
        .map(Artifact::Table)
        .map_err(StageError::other)
}

fn values(ctx: &Context, port: &str) -> Result<Vec<f64>, StageError> {
    let t = ctx.table(port)?;
    let col = t
        .column_by_name("value")
        .and_then(|c| c.as_any().downcast_ref::<Float64Array>())
        .ok_or_else(|| StageError::bad_input(port, "no float64 column `value`"))?;
    Ok(col.values().to_vec())
}

fn single(name: &str, a: Artifact) -> Outputs {
    BTreeMap::from([(name.to_string(), a)])
}

/// Label metadata of `constant`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct Meta {
    /// Written into the table's schema metadata.
    pub label: String,
}

impl Default for Meta {
    fn default() -> Self {
        Self { label: "constant".into() }
    }
}

/// Parameters of `constant`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ConstantParams {
    /// The value of every row.
    pub value: f64,
    /// How many rows (1 to 1000000).
    pub rows: u32,
    /// Add the stage seed to the value.
    pub add_seed: bool,
    pub meta: Meta,
}

impl Default for ConstantParams {
    fn default() -> Self {
        Self { value: 0.0, rows: 1, add_seed: false, meta: Meta::default() }
    }
}

/// `constant`: a table of `rows` copies of `value`.
pub struct Constant;

impl StageKind for Constant {
    type Params = ConstantParams;
    const KIND: &'static str = "constant";
    const VERSION: u32 = 1;
    const DOC: &'static str = "a table of `rows` copies of `value` (test stage)";
    const INPUTS: &'static [Port] = &[];
    const OUTPUTS: &'static [Port] = &[Port::new("value", NUMBER, "the numbers")];

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        if !(1..=1_000_000).contains(&p.rows) {
            return Err(ParamError::new(
                "rows",
                format!("must be between 1 and 1000000, got {}", p.rows),
            ));
        }
        if !p.value.is_finite() {
            return Err(ParamError::new("value", "must be finite"));
        }
        Ok(())
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let v = p.value + if p.add_seed { ctx.seed() as f64 } else { 0.0 };
        Ok(single("value", number_table(vec![v; p.rows as usize], &p.meta.label)?))
    }
}

/// Parameters of `add`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct AddParams {
    /// Added to every sum.
    pub offset: f64,
}

/// `add`: `a + b + offset`, row by row (`b` optional).
pub struct Add;

impl StageKind for Add {
    type Params = AddParams;
    const KIND: &'static str = "add";
    const VERSION: u32 = 1;
    const DOC: &'static str = "row-wise a + b + offset (test stage)";
    const INPUTS: &'static [Port] = &[
        Port::new("a", NUMBER, "first term"),
        Port::optional("b", NUMBER, "second term (optional)"),
    ];
    const OUTPUTS: &'static [Port] = &[Port::new("sum", NUMBER, "the sums")];

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let a = values(ctx, "a")?;
        let b = if ctx.get("b").is_some() { values(ctx, "b")? } else { vec![0.0; a.len()] };
        if a.len() != b.len() {
            return Err(StageError::failed(format!(
                "a has {} rows but b has {}",
                a.len(),
                b.len()
            )));
        }
        let sum = a.iter().zip(&b).map(|(x, y)| x + y + p.offset).collect();
        Ok(single("sum", number_table(sum, "sum")?))
    }
}

/// `sum`: the sum of every row of every connected input (a variadic port).
pub struct Sum;

impl StageKind for Sum {
    type Params = AddParams;
    const KIND: &'static str = "sum";
    const VERSION: u32 = 1;
    const DOC: &'static str = "the total of all inputs, any names (test stage)";
    const INPUTS: &'static [Port] = &[Port::variadic("terms", NUMBER, "any number of inputs")];
    const OUTPUTS: &'static [Port] = &[Port::new("total", NUMBER, "one row")];

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let mut total = p.offset;
        let names: Vec<String> = ctx.inputs().map(|(n, _)| n.to_string()).collect();
        for n in names {
            total += values(ctx, &n)?.iter().sum::<f64>();
        }
        Ok(single("total", number_table(vec![total], "sum")?))
    }
}

/// Parameters of `fail`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct FailParams {
    /// The error message.
    pub message: String,
}

impl Default for FailParams {
    fn default() -> Self {
        Self { message: "failed on purpose".into() }
    }
}

/// `fail`: always fails with `message`.
pub struct Fail;

#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct Cause(String);

#[derive(Debug, thiserror::Error)]
#[error("the fail stage gave up")]
struct GaveUp(#[source] Cause);

impl StageKind for Fail {
    type Params = FailParams;
    const KIND: &'static str = "fail";
    const VERSION: u32 = 1;
    const DOC: &'static str = "always fails with `message` (test stage)";
    const INPUTS: &'static [Port] = &[Port::optional("input", NUMBER, "ignored")];
    const OUTPUTS: &'static [Port] = &[Port::new("value", NUMBER, "never written")];

    fn run(p: &Self::Params, _ctx: &Context) -> Result<Outputs, StageError> {
        Err(StageError::other(GaveUp(Cause(p.message.clone()))))
    }
}

/// Parameters of `sleep`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SleepParams {
    /// Milliseconds to wait (at most 60000).
    pub ms: u64,
}

/// `sleep`: waits `ms` milliseconds in ten steps (reporting progress), then passes its input
/// through. It saves the number of steps done as its resumable state, so an interrupted run
/// continues where it stopped (and says so).
pub struct Sleep;

impl StageKind for Sleep {
    type Params = SleepParams;
    const KIND: &'static str = "sleep";
    const VERSION: u32 = 1;
    const DOC: &'static str = "waits `ms` milliseconds, then passes its input through (test stage)";
    const INPUTS: &'static [Port] = &[Port::new("input", NUMBER, "passed through")];
    const OUTPUTS: &'static [Port] = &[Port::new("output", NUMBER, "the input, unchanged")];

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        if p.ms > 60_000 {
            return Err(ParamError::new("ms", format!("must be at most 60000, got {}", p.ms)));
        }
        Ok(())
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let steps = 10u64;
        ctx.progress().set_total(steps);
        let saved = ctx.resume_state().and_then(|s| Some(u64::from_le_bytes(s.try_into().ok()?)));
        let mut done = saved.filter(|&d| d < steps).unwrap_or(0);
        if done > 0 {
            ctx.progress().message(&format!("resuming after {done} of {steps} steps"));
            ctx.progress().advance(done);
        }
        let mut last_save = Instant::now();
        while done < steps {
            std::thread::sleep(Duration::from_micros(p.ms * 100));
            done += 1;
            ctx.progress().advance(1);
            if done < steps && ctx.save_due(last_save) {
                ctx.save_state(&done.to_le_bytes())?;
                last_save = Instant::now();
            }
        }
        let t = ctx.table("input")?.clone();
        Ok(single("output", Artifact::Table(t)))
    }
}

/// Parameters of `meet`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct MeetParams {
    /// The meeting folder (shared by the stages that meet).
    pub dir: String,
    /// This stage's name in the folder (distinct per stage).
    pub me: String,
    /// How many stages must have arrived (this one included) before any leaves.
    pub count: usize,
    /// Give up (and fail) after this many milliseconds.
    pub timeout_ms: u64,
}

impl Default for MeetParams {
    fn default() -> Self {
        Self { dir: String::new(), me: String::new(), count: 1, timeout_ms: 120_000 }
    }
}

/// `meet`: writes its name into `dir`, then waits until `count` names are there, then passes its
/// input through. Stages that meet can only all finish if they ran at the same time, so a run
/// that succeeds proves concurrency without looking at a clock.
pub struct Meet;

impl StageKind for Meet {
    type Params = MeetParams;
    const KIND: &'static str = "meet";
    const VERSION: u32 = 1;
    const DOC: &'static str =
        "waits until `count` meet stages arrived in `dir`, then passes its input through (test stage)";
    const INPUTS: &'static [Port] = &[Port::new("input", NUMBER, "passed through")];
    const OUTPUTS: &'static [Port] = &[Port::new("output", NUMBER, "the input, unchanged")];

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let dir = std::path::Path::new(&p.dir);
        let io = |e: std::io::Error| StageError::failed(format!("`{}`: {e}", dir.display()));
        std::fs::create_dir_all(dir).map_err(io)?;
        std::fs::write(dir.join(&p.me), b"").map_err(io)?;
        let start = Instant::now();
        loop {
            let here = std::fs::read_dir(dir).map_err(io)?.count();
            if here >= p.count {
                break;
            }
            if start.elapsed() > Duration::from_millis(p.timeout_ms) {
                return Err(StageError::failed(format!(
                    "only {here} of {} arrived in {} ms",
                    p.count, p.timeout_ms
                )));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let t = ctx.table("input")?.clone();
        Ok(single("output", Artifact::Table(t)))
    }
}

/// Parameters of `text`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TextParams {
    /// The file's content.
    pub text: String,
}

/// `text`: a text file, optionally followed by the values of its input.
pub struct Text;

impl StageKind for Text {
    type Params = TextParams;
    const KIND: &'static str = "text";
    const VERSION: u32 = 1;
    const DOC: &'static str = "a text file: `text`, then the input's values (test stage)";
    const INPUTS: &'static [Port] = &[Port::optional("input", NUMBER, "values appended")];
    const OUTPUTS: &'static [Port] = &[Port::new("file", TEXT, "the text")];

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let mut out = p.text.clone();
        if ctx.get("input").is_some() {
            for v in values(ctx, "input")? {
                out.push_str(&format!("\n{v}"));
            }
        }
        Ok(single("file", Artifact::File(out.into_bytes())))
    }
}

/// Parameters of `noise`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseParams {
    /// The file's size in bytes (at most 1 GiB).
    pub bytes: u64,
}

/// A binary file.
pub const BLOB: ArtifactType =
    ArtifactType { name: "blob", form: Form::File { extension: "bin" }, version: 1 };

/// `noise`: a file of `bytes` pseudo-random bytes from the seed (xorshift64*), incompressible,
/// for tests of large objects.
pub struct Noise;

impl StageKind for Noise {
    type Params = NoiseParams;
    const KIND: &'static str = "noise";
    const VERSION: u32 = 1;
    const DOC: &'static str = "a file of `bytes` pseudo-random bytes from the seed (test stage)";
    const INPUTS: &'static [Port] = &[];
    const OUTPUTS: &'static [Port] = &[Port::new("file", BLOB, "the bytes")];

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        if p.bytes > 1 << 30 {
            return Err(ParamError::new(
                "bytes",
                format!("must be at most 1 GiB, got {}", p.bytes),
            ));
        }
        Ok(())
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let mut x = ctx.seed() | 1;
        let mut out = Vec::with_capacity(p.bytes as usize + 8);
        while (out.len() as u64) < p.bytes {
            x ^= x >> 12;
            x ^= x << 25;
            x ^= x >> 27;
            out.extend_from_slice(&x.wrapping_mul(0x2545_f491_4f6c_dd1d).to_le_bytes());
        }
        out.truncate(p.bytes as usize);
        Ok(single("file", Artifact::File(out)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn add_sums_row_by_row() {
        let a = number_table(vec![1.0, 2.0], "a").unwrap();
        let b = number_table(vec![10.0, 20.0], "b").unwrap();
        let ctx = Context::for_test([("a".to_string(), a), ("b".to_string(), b)], 0);
        let out = Add::run(&AddParams { offset: 0.5 }, &ctx).unwrap();
        let Artifact::Table(t) = &out["sum"] else { panic!("not a table") };
        let col = t.column(0).as_any().downcast_ref::<Float64Array>().unwrap();
        assert_eq!(col.values().to_vec(), vec![11.5, 22.5]);
    }

    #[test]
    fn constant_checks_its_range_and_uses_the_seed() {
        assert!(Constant::validate(&ConstantParams { rows: 0, ..Default::default() }).is_err());
        let ctx = Context::for_test([], 5);
        let out = Constant::run(
            &ConstantParams { value: 1.0, add_seed: true, ..Default::default() },
            &ctx,
        )
        .unwrap();
        let Artifact::Table(t) = &out["value"] else { panic!("not a table") };
        assert_eq!(t.column(0).as_any().downcast_ref::<Float64Array>().unwrap().value(0), 6.0);
        assert_eq!(t.schema().metadata().get("label").map(String::as_str), Some("constant"));
    }

    #[test]
    fn fail_fails_with_a_chain() {
        let e = Fail::run(&FailParams::default(), &Context::for_test([], 0)).unwrap_err();
        assert_eq!(e.to_string(), "the fail stage gave up");
    }
}
