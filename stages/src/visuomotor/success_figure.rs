//! The `success_figure` stage kind (`specs/visuomotor.md`, "Outputs": the success table as a
//! figure): the `success` tables of `evaluate_policy`, connected under names of your choosing
//! (one per policy: `teacher`, `none`, `bilstm`, `expert`), as bars of success rate.
//!
//! | element | what |
//! |---|---|
//! | panel | one per task and condition present in any table (tasks `pick`, `push`, conditions `benign`, `physical`, `visual` in that order, others after by name), stacked |
//! | group | one per object (the seed's table order: bowl, towel, ball, plate, dumbbell, box), then `mean` |
//! | bar | one per connected table, in the legend's colors: successes / episodes of its rows of that task, condition and object, summed over colours |
//! | count | `successes/episodes` above each bar; `–` where a table has no episode there |
//! | `mean` | all of a table's successes in the panel over all its episodes there: the mean of its objects' rates when each object has as many episodes (as `evaluate_policy` gives) |
//!
//! The tables' own `policy` column is not read (every learned policy says `learned`): the name a
//! table is connected under is its label. A table must have the columns of `evaluate_policy`'s
//! `success` (`policy`, `object`, `colour`, `task`, `condition` utf8; `episodes`, `successes`
//! uint32; `rate` float64); anything else is an error naming the input. The PNG's bytes depend
//! only on the tables and the parameters.

mod draw;

use std::collections::BTreeMap;

use arrow::array::{Array, AsArray, StringArray, UInt32Array};
use arrow::datatypes::UInt32Type;
use arrow::record_batch::RecordBatch;
use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use visuomotor::sim::objects::ObjectKind;
use visuomotor::sim::runner::Condition;
use visuomotor::sim::task::TaskKind;

use super::evaluate_policy::{success_schema, SUCCESS};
use crate::artifacts::{FIGURE, SVG};
use crate::figure::{named_order, Drawing};

pub use draw::Figure;

/// The `success_figure` kind.
pub struct SuccessFigure;

/// The `with:` block of `success_figure`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SuccessFigureParams {
    /// Title above the panels; empty for none.
    pub title: String,
    /// Figure width in pixels.
    pub width: u32,
    /// Height of each panel (task and condition) in pixels.
    pub panel_height: u32,
    /// Tables drawn first (leftmost in each group, first in the legend), in this order; the
    /// others follow in name order.
    pub order: Vec<String>,
    /// Legend labels by table name, e.g. `{ none: "no attention" }`; default: the name.
    pub labels: BTreeMap<String, String>,
}

impl Default for SuccessFigureParams {
    fn default() -> Self {
        Self {
            title: String::new(),
            width: 960,
            panel_height: 260,
            order: Vec::new(),
            labels: BTreeMap::new(),
        }
    }
}

const MIN_WIDTH: u32 = 320;
const MAX_SIDE: u32 = 8192;
const MIN_PANEL: u32 = 140;
const MAX_PANEL: u32 = 2000;

impl StageKind for SuccessFigure {
    type Params = SuccessFigureParams;
    const KIND: &'static str = "success_figure";
    const VERSION: u32 = 1;
    const DOC: &'static str = "success rate per object of several policies (evaluate_policy's \
        success tables, by name), a panel per task and condition, with the counts and a mean \
        (PNG and SVG)";
    const INPUTS: &'static [Port] = &[Port::variadic(
        "tables",
        SUCCESS,
        "success tables (evaluate_policy), any number; the name each is connected under labels \
         its bars",
    )];
    const OUTPUTS: &'static [Port] = &[
        Port::new("figure", FIGURE, "the bars as PNG"),
        Port::new("svg", SVG, "the same figure as SVG"),
    ];

    fn validate(p: &Self::Params) -> Result<(), ParamError> {
        if !(MIN_WIDTH..=MAX_SIDE).contains(&p.width) {
            return Err(ParamError::new(
                "width",
                format!("must be between {MIN_WIDTH} and {MAX_SIDE} pixels, got {}", p.width),
            ));
        }
        if !(MIN_PANEL..=MAX_PANEL).contains(&p.panel_height) {
            return Err(ParamError::new(
                "panel_height",
                format!(
                    "must be between {MIN_PANEL} and {MAX_PANEL} pixels, got {}",
                    p.panel_height
                ),
            ));
        }
        Ok(())
    }

    fn run(p: &Self::Params, ctx: &Context) -> Result<Outputs, StageError> {
        let connected: Vec<&str> = ctx.inputs().map(|(n, _)| n).collect();
        let names = named_order(&connected, &p.order, &p.labels, "success table")?;
        let mut tables = Vec::with_capacity(names.len());
        for name in names {
            let Some(Artifact::Table(t)) = ctx.inputs().find(|(n, _)| *n == name).map(|(_, a)| a)
            else {
                return Err(StageError::bad_input(name, "expected a success table, got a file"));
            };
            let label = p.labels.get(name).map_or(name, String::as_str).to_string();
            tables.push((label, read_counts(name, t)?));
        }
        let figure = Figure::new(&tables, p);
        Ok(Outputs::from([
            ("figure".to_string(), Artifact::File(figure.png()?)),
            ("svg".to_string(), Artifact::File(figure.svg()?.into_bytes())),
        ]))
    }
}

/// Where a count belongs: task, condition and object, each as (its rank, its name), so that
/// the known names sort in the spec's order and others after them by name.
pub type Key = ((usize, String), (usize, String), (usize, String));

/// One table's successes and episodes per task, condition and object, summed over colours.
pub type Counts = BTreeMap<Key, (u32, u32)>;

/// The rank of `name` among `known`: its position, or after all of them.
fn ranked(known: impl Iterator<Item = &'static str>, name: &str) -> (usize, String) {
    let mut n = 0;
    for (i, k) in known.enumerate() {
        if k == name {
            return (i, name.to_string());
        }
        n = i + 1;
    }
    (n, name.to_string())
}

/// The key of a task, condition and object.
pub fn key(task: &str, condition: &str, object: &str) -> Key {
    (
        ranked(TaskKind::ALL.iter().map(|t| t.name()), task),
        ranked(Condition::ALL.iter().map(|c| c.name()), condition),
        ranked(ObjectKind::ALL.iter().map(|o| o.name()), object),
    )
}

/// Reads the success table connected under `name` (see the module documentation).
pub fn read_counts(name: &str, table: &RecordBatch) -> Result<Counts, StageError> {
    let schema = success_schema();
    let bad = |message: String| {
        let columns: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
        StageError::bad_input(
            name,
            format!("not a success table of evaluate_policy ({}): {message}", columns.join(", ")),
        )
    };
    for field in schema.fields() {
        let (column, ty) = (field.name(), field.data_type());
        let Some(c) = table.column_by_name(column) else {
            return Err(bad(format!("missing column `{column}`")));
        };
        if c.data_type() != ty {
            return Err(bad(format!("column `{column}` is {}, expected {ty}", c.data_type())));
        }
    }
    let (task, condition, object) =
        (text(table, "task"), text(table, "condition"), text(table, "object"));
    let (episodes, successes) = (count(table, "episodes"), count(table, "successes"));
    let columns: [&dyn Array; 5] = [task, condition, object, episodes, successes];
    let mut counts = Counts::new();
    for row in 0..table.num_rows() {
        if columns.iter().any(|c| c.is_null(row)) {
            return Err(bad(format!("row {row}: null value")));
        }
        let (e, s) = (episodes.value(row), successes.value(row));
        if s > e {
            return Err(bad(format!("row {row}: {s} successes in {e} episodes")));
        }
        let cell = counts
            .entry(key(task.value(row), condition.value(row), object.value(row)))
            .or_default();
        cell.0 += s;
        cell.1 += e;
    }
    if counts.values().all(|c| c.1 == 0) {
        return Err(bad("no episodes: nothing to draw".to_string()));
    }
    Ok(counts)
}

/// The utf8 column `name` of a checked table.
fn text<'a>(table: &'a RecordBatch, name: &str) -> &'a StringArray {
    table.column_by_name(name).expect("checked").as_string()
}

/// The uint32 column `name` of a checked table.
fn count<'a>(table: &'a RecordBatch, name: &str) -> &'a UInt32Array {
    table.column_by_name(name).expect("checked").as_primitive::<UInt32Type>()
}

#[cfg(test)]
mod tests;
