//! The `training_curves` stage kind: per-iteration curves of training logs (`train_gan`,
//! `pg_finetune`), several logs overlaid by the names they are connected under (for example
//! `pg` and `plain`), one panel per quantity, sharing the iteration axis:
//!
//! | panel | columns |
//! |---|---|
//! | discriminator loss | `loss_d` |
//! | generator loss | `loss_g` |
//! | mean D output | `d_real` (solid), `d_fake` (dashed), on [0, 1] |
//! | batch quality | `quality_mean`, with a ±`quality_std` band where the log has it |
//! | discriminator updates | `d_updated`, as the share of iterations that updated D |
//! | one per other column | any other numeric or boolean column, under its own name (with what it means for the finetune's diagnostics) |
//!
//! A panel is drawn when at least one log has its column with a value, so logs of different
//! versions (a plain log without quality, a finetune log with diagnostic columns added) overlay
//! without configuration; null and non-finite values leave gaps. With `moving_average` set, each
//! curve is drawn faint as logged and in full color as the trailing mean over that many
//! iterations (fewer at the start); boolean columns are always drawn as such a moving share
//! (over 25 iterations when `moving_average` is off). The same drawing code makes the curves
//! of `pipeline report`.

mod draw;

use std::collections::BTreeMap;

use arrow::array::{Array, ArrayRef, BooleanArray};
use arrow::compute::cast;
use arrow::datatypes::DataType;
use arrow::record_batch::RecordBatch;
use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifacts::{FIGURE, LOG, SVG};
use crate::figure::Drawing;

pub use draw::Figure;

/// The `training_curves` kind.
pub struct TrainingCurves;

/// The `with:` block of `training_curves`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TrainingCurvesParams {
    /// Window of the trailing moving average, in iterations; 0 or 1 draws the values as logged.
    pub moving_average: u32,
    /// Title above the panels; empty for none.
    pub title: String,
    /// Figure width in pixels.
    pub width: u32,
    /// Height of each panel in pixels (the figure grows with the number of panels).
    pub panel_height: u32,
    /// Logs drawn first (and listed first in the legend), in this order; the others follow in
    /// name order. A name that is not connected is an error.
    pub order: Vec<String>,
    /// Legend labels by log name, e.g. `{ pg: "policy gradient" }`; default: the name. A name
    /// that is not connected is an error.
    pub labels: BTreeMap<String, String>,
}

impl Default for TrainingCurvesParams {
    fn default() -> Self {
        Self {
            moving_average: 0,
            title: String::new(),
            width: 960,
            panel_height: 220,
            order: Vec::new(),
            labels: BTreeMap::new(),
        }
    }
}

const MIN_WIDTH: u32 = 240;
const MAX_SIDE: u32 = 8192;
const MIN_PANEL: u32 = 120;
const MAX_PANEL: u32 = 2000;
const MAX_WINDOW: u32 = 100_000;
/// The window of the moving share of boolean columns when `moving_average` is off.
pub const BOOLEAN_WINDOW: u32 = 25;

impl StageKind for TrainingCurves {
    type Params = TrainingCurvesParams;
    const KIND: &'static str = "training_curves";
    const VERSION: u32 = 1;
    const DOC: &'static str = "per-iteration curves of training logs (losses, mean D outputs, \
        batch quality ± std), several logs overlaid by name, with an optional moving average \
        (PNG and SVG)";
    const INPUTS: &'static [Port] = &[Port::variadic(
        "logs",
        LOG,
        "any number of training logs; the name each is connected under labels its curves",
    )];
    const OUTPUTS: &'static [Port] = &[
        Port::new("figure", FIGURE, "the curves as PNG"),
        Port::new("svg", SVG, "the same figure as SVG"),
    ];

    fn validate(params: &TrainingCurvesParams) -> Result<(), ParamError> {
        if params.width < MIN_WIDTH || params.width > MAX_SIDE {
            return Err(ParamError::new(
                "width",
                format!("must be between {MIN_WIDTH} and {MAX_SIDE} pixels, got {}", params.width),
            ));
        }
        if !(MIN_PANEL..=MAX_PANEL).contains(&params.panel_height) {
            return Err(ParamError::new(
                "panel_height",
                format!(
                    "must be between {MIN_PANEL} and {MAX_PANEL} pixels, got {}",
                    params.panel_height
                ),
            ));
        }
        if params.moving_average > MAX_WINDOW {
            return Err(ParamError::new(
                "moving_average",
                format!("must be at most {MAX_WINDOW} iterations"),
            ));
        }
        Ok(())
    }

    fn run(params: &TrainingCurvesParams, ctx: &Context) -> Result<Outputs, StageError> {
        let mut tables = Vec::new();
        for (name, artifact) in ctx.inputs() {
            let Artifact::Table(table) = artifact else {
                return Err(StageError::bad_input(name, "expected a log table, got a file"));
            };
            tables.push((name.to_string(), table));
        }
        let connected: Vec<&str> = tables.iter().map(|(n, _)| n.as_str()).collect();
        let names = crate::figure::named_order(&connected, &params.order, &params.labels, "log")?;
        let logs = names
            .iter()
            .map(|name| {
                let (_, table) = tables.iter().find(|(n, _)| n == name).expect("a connected log");
                Log::from_table(name, table)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let figure = Figure::new(logs, params)?;
        Ok(Outputs::from([
            ("figure".to_string(), Artifact::File(figure.png()?)),
            ("svg".to_string(), Artifact::File(figure.svg()?.into_bytes())),
        ]))
    }
}

/// One training log as drawn: the iteration of every row and each drawable column.
#[derive(Clone, Debug, PartialEq)]
pub struct Log {
    pub name: String,
    pub iterations: Vec<f64>,
    /// Numeric and boolean columns other than `iteration`, in table order; `None` for null and
    /// non-finite values (booleans as 0 and 1).
    pub columns: Vec<Column>,
}

/// One column of a log.
#[derive(Clone, Debug, PartialEq)]
pub struct Column {
    pub name: String,
    pub boolean: bool,
    pub values: Vec<Option<f64>>,
}

impl Log {
    /// Reads the log connected (or shown) under `name`. It needs an integer `iteration` column
    /// and at least one row; columns that are neither numeric nor boolean are left out.
    pub fn from_table(name: &str, table: &RecordBatch) -> Result<Log, StageError> {
        let bad = |message: String| StageError::bad_input(name, message);
        let Some(iteration) = table.column_by_name("iteration") else {
            let columns: Vec<_> =
                table.schema().fields().iter().map(|f| f.name().clone()).collect();
            return Err(bad(format!("no `iteration` column (columns: {})", columns.join(", "))));
        };
        if !iteration.data_type().is_integer() {
            return Err(bad(format!(
                "column `iteration` is {}, expected an integer",
                iteration.data_type()
            )));
        }
        if table.num_rows() == 0 {
            return Err(bad(format!("log `{name}` has no rows")));
        }
        let iterations = floats(iteration)
            .map_err(|e| bad(format!("column `iteration`: {e}")))?
            .into_iter()
            .enumerate()
            .map(|(row, v)| v.ok_or_else(|| bad(format!("row {row}: `iteration` is null"))))
            .collect::<Result<Vec<f64>, _>>()?;
        let mut columns = Vec::new();
        for (field, array) in table.schema().fields().iter().zip(table.columns()) {
            if field.name() == "iteration" {
                continue;
            }
            let boolean = array.data_type() == &DataType::Boolean;
            if !(boolean || array.data_type().is_numeric()) {
                continue;
            }
            let values =
                floats(array).map_err(|e| bad(format!("column `{}`: {e}", field.name())))?;
            columns.push(Column { name: field.name().clone(), boolean, values });
        }
        Ok(Log { name: name.to_string(), iterations, columns })
    }

    /// The column named `name`, if the log has it with at least one value.
    pub fn column(&self, name: &str) -> Option<&Column> {
        self.columns.iter().find(|c| c.name == name && c.values.iter().any(Option::is_some))
    }
}

/// A numeric or boolean column as `f64`s; `None` for nulls and non-finite values.
fn floats(array: &ArrayRef) -> Result<Vec<Option<f64>>, arrow::error::ArrowError> {
    if let Some(b) = array.as_any().downcast_ref::<BooleanArray>() {
        return Ok(b.iter().map(|v| v.map(|v| if v { 1.0 } else { 0.0 })).collect());
    }
    let cast = cast(array, &DataType::Float64)?;
    let values = cast
        .as_any()
        .downcast_ref::<arrow::array::Float64Array>()
        .ok_or_else(|| arrow::error::ArrowError::CastError("not float64 after a cast".into()))?;
    Ok(values.iter().map(|v| v.filter(|v| v.is_finite())).collect())
}

/// The trailing moving average of `values` over `window` rows: at row i the mean of the values
/// present among rows `i − window + 1 ..= i` (fewer at the start), `None` where row i itself
/// has no value. A window of 0 or 1 returns the values as they are.
pub fn moving_average(values: &[Option<f64>], window: usize) -> Vec<Option<f64>> {
    if window <= 1 {
        return values.to_vec();
    }
    (0..values.len())
        .map(|i| {
            values[i]?;
            let present: Vec<f64> =
                values[(i + 1).saturating_sub(window)..=i].iter().flatten().copied().collect();
            Some(present.iter().sum::<f64>() / present.len() as f64)
        })
        .collect()
}

#[cfg(test)]
mod tests;
