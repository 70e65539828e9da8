//! The `compare` stage kind: a treatment against a control over replicates. Both inputs are
//! gathered scores (`quality_pg.scores[*]`: one table with the axis columns of every instance,
//! see `engine::artifact::gather_tables`); a plain scores table counts as one replicate.
//!
//! Pairing: every treatment replicate (one combination of its axis values) is paired with the
//! control replicate that has the same values on the control's axes, which must be a subset of
//! the treatment's. Treatment axes the control does not have form *groups* (for example the
//! weighting variants of a finetune compared against one plain control per seed): each group
//! gets its own pooled estimate.
//!
//! Per replicate (definitions in [`stats`]): n, means and sample standard deviations, the shift
//! (mean_t − mean_c) / std_c with its `confidence` interval (Welch's interval of the difference
//! of means divided by std_c), Welch's t, degrees of freedom and two-sided p, the Mann–Whitney U
//! and two-sided p. Per group, pooled over its replicates: the mean shift with a seeded bootstrap
//! percentile interval, and a sign test (two-sided binomial) of how many replicates moved in the
//! objective's direction (lower scores for `minimize`). A forest plot shows every interval.

mod forest;
pub mod stats;
#[cfg(test)]
mod tests;

use std::collections::BTreeMap;
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, BooleanArray, Float64Array, StringArray, UInt32Array, UInt64Array,
};
use arrow::compute::take;
use arrow::datatypes::{Field, Schema};
use arrow::record_batch::RecordBatch;
use arrow::util::display::array_value_to_string;
use engine::artifact::gathered_axes;
use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifacts::{COMPARISON, FIGURE, SCORES, SVG};
use crate::figure::Drawing;
use crate::series::Series;
use stats::{bootstrap_interval, mann_whitney, sign_test, student_quantile, welch, Moments};

/// The `compare` kind.
pub struct Compare;

/// Which way the treatment should move the scores.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Objective {
    #[default]
    Minimize,
    Maximize,
}

/// The `with:` block of `compare`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct CompareParams {
    /// `minimize` (lower scores are the treatment's aim, as for the paper's adversarial objects)
    /// or `maximize`: `favors_treatment` and the sign test count the replicates whose shift goes
    /// that way.
    pub objective: Objective,
    /// Level of every interval (per replicate: Welch's; pooled: the bootstrap percentile).
    pub confidence: f64,
    /// Bootstrap resamples of the replicate shifts (seeded by the stage's seed).
    pub bootstrap: u32,
    /// The treatment's name in the figure.
    pub treatment_label: String,
    /// The control's name in the figure.
    pub control_label: String,
    /// Figure title (empty for none).
    pub title: String,
    /// Figure width in pixels (the height follows the number of rows).
    pub width: u32,
}

impl Default for CompareParams {
    fn default() -> Self {
        Self {
            objective: Objective::Minimize,
            confidence: 0.95,
            bootstrap: 10_000,
            treatment_label: "treatment".to_string(),
            control_label: "control".to_string(),
            title: String::new(),
            width: 900,
        }
    }
}

impl StageKind for Compare {
    type Params = CompareParams;
    const KIND: &'static str = "compare";
    const VERSION: u32 = 2;
    const DOC: &'static str = "a treatment against a control over replicates (gathered scores \
        paired by axis values): per replicate the shift in control standard deviations, Welch's \
        t-test and Mann–Whitney; pooled, the mean shift with a seeded bootstrap interval and a \
        sign test; a forest plot";
    const INPUTS: &'static [Port] = &[
        Port::new(
            "treatment",
            SCORES,
            "scores of the treatment, usually gathered over replicates (`stage.scores[*]`)",
        ),
        Port::new(
            "control",
            SCORES,
            "scores of the control, gathered over the same replicates (its axes a subset of the \
             treatment's)",
        ),
    ];
    const OUTPUTS: &'static [Port] = &[
        Port::new(
            "table",
            COMPARISON,
            "one row per replicate and one pooled row per group: the axis columns, row, \
             replicates, n, means, stds, shift_std with shift_low/shift_high, Welch t/df/p, \
             Mann–Whitney U/p, favors_treatment, sign_test_p",
        ),
        Port::new("figure", FIGURE, "the forest plot as PNG"),
        Port::new("svg", SVG, "the forest plot as SVG"),
    ];

    fn validate(p: &CompareParams) -> Result<(), ParamError> {
        if !(p.confidence > 0.0 && p.confidence < 1.0) {
            return Err(ParamError::new("confidence", "must lie strictly between 0 and 1"));
        }
        if p.bootstrap < 100 {
            return Err(ParamError::new("bootstrap", "must be at least 100 resamples"));
        }
        if !(300..=8192).contains(&p.width) {
            return Err(ParamError::new("width", "must lie in 300..=8192 pixels"));
        }
        Ok(())
    }

    fn run(p: &CompareParams, ctx: &Context) -> Result<Outputs, StageError> {
        let treatment = ctx.table("treatment")?;
        let control = ctx.table("control")?;
        let comparison = compare(p, treatment, control, ctx.seed())?;
        let figure = forest::Forest::new(p, &comparison);
        Ok(Outputs::from([
            ("table".to_string(), Artifact::Table(comparison.table()?)),
            ("figure".to_string(), Artifact::File(figure.png()?)),
            ("svg".to_string(), Artifact::File(figure.svg()?.into_bytes())),
        ]))
    }
}

/// One replicate's rows of a gathered table.
struct Replicate {
    /// Axis name → label (the value as text).
    labels: BTreeMap<String, String>,
    /// A row holding its axis values (for the typed axis columns of the output).
    row: usize,
    series: Series,
}

/// The replicates of `table` by its axis columns, in the order they first appear.
fn replicates(
    port: &str,
    table: &RecordBatch,
) -> Result<(Vec<String>, Vec<Replicate>), StageError> {
    let axes = gathered_axes(table);
    let mut columns = Vec::with_capacity(axes.len());
    for axis in &axes {
        let Some(c) = table.column_by_name(axis) else {
            return Err(StageError::bad_input(port, format!("axis column `{axis}` is missing")));
        };
        columns.push(c.clone());
    }
    let mut order: Vec<BTreeMap<String, String>> = Vec::new();
    let mut rows: BTreeMap<Vec<String>, Vec<u32>> = BTreeMap::new();
    for row in 0..table.num_rows() {
        let mut key = Vec::with_capacity(axes.len());
        for c in &columns {
            key.push(array_value_to_string(c, row).map_err(StageError::other)?);
        }
        let entry = rows.entry(key.clone()).or_default();
        if entry.is_empty() {
            order.push(axes.iter().cloned().zip(key).collect());
        }
        entry.push(row as u32);
    }
    if table.num_rows() == 0 {
        order.push(BTreeMap::new());
        rows.insert(Vec::new(), Vec::new());
    }
    let mut out = Vec::with_capacity(order.len());
    for labels in order {
        let key: Vec<String> = axes.iter().map(|a| labels[a].clone()).collect();
        let indices = UInt32Array::from(rows[&key].clone());
        let columns: Vec<ArrayRef> = table
            .columns()
            .iter()
            .map(|c| take(c.as_ref(), &indices, None))
            .collect::<Result<_, _>>()
            .map_err(StageError::other)?;
        let sub = RecordBatch::try_new(table.schema(), columns).map_err(StageError::other)?;
        let name = replicate_name(port, &labels);
        let series = Series::from_artifact(&name, &Artifact::Table(sub))?;
        let row = rows[&key].first().copied().unwrap_or(0) as usize;
        out.push(Replicate { labels, row, series });
    }
    Ok((axes, out))
}

fn replicate_name(port: &str, labels: &BTreeMap<String, String>) -> String {
    if labels.is_empty() {
        return port.to_string();
    }
    let parts: Vec<String> = labels.iter().map(|(k, v)| format!("{k}={v}")).collect();
    format!("{port}[{}]", parts.join(","))
}

/// One row of the output.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Row {
    /// Row of the treatment table holding the axis values; `None` for a pooled row.
    pub treatment_row: Option<usize>,
    /// Group axis labels (for pooled rows and the figure) and, for replicate rows, all labels.
    pub labels: BTreeMap<String, String>,
    pub group: BTreeMap<String, String>,
    pub replicates: u32,
    pub n: Option<(u64, u64)>,
    pub nan: Option<(u64, u64)>,
    pub means: Option<(f64, f64)>,
    pub stds: Option<(f64, f64)>,
    pub shift: f64,
    pub low: f64,
    pub high: f64,
    pub welch: Option<(f64, f64, f64)>,
    pub mann_whitney: Option<(f64, f64)>,
    pub favors: bool,
    pub sign_test_p: Option<f64>,
}

/// Everything `compare` computed.
pub(crate) struct Comparison {
    pub axes: Vec<String>,
    pub group_axes: Vec<String>,
    /// The treatment table's axis columns, for the typed output columns.
    axis_columns: Vec<ArrayRef>,
    pub rows: Vec<Row>,
    pub objective: Objective,
    pub confidence: f64,
    bootstrap: u32,
    seed: u64,
}

fn compare(
    p: &CompareParams,
    treatment: &RecordBatch,
    control: &RecordBatch,
    seed: u64,
) -> Result<Comparison, StageError> {
    let (t_axes, t_reps) = replicates("treatment", treatment)?;
    let (c_axes, c_reps) = replicates("control", control)?;
    if let Some(extra) = c_axes.iter().find(|a| !t_axes.contains(a)) {
        return Err(StageError::bad_input(
            "control",
            format!(
                "its axis `{extra}` is not an axis of the treatment ({}); pairing needs the \
                 control's axes among the treatment's",
                if t_axes.is_empty() { "none".to_string() } else { t_axes.join(", ") }
            ),
        ));
    }
    let group_axes: Vec<String> = t_axes.iter().filter(|a| !c_axes.contains(a)).cloned().collect();
    let sign = match p.objective {
        Objective::Minimize => -1.0,
        Objective::Maximize => 1.0,
    };
    let q = 0.5 + p.confidence / 2.0;
    let mut groups: Vec<(BTreeMap<String, String>, Vec<Row>)> = Vec::new();
    for t in &t_reps {
        let pair: BTreeMap<String, String> =
            c_axes.iter().map(|a| (a.clone(), t.labels[a].clone())).collect();
        let Some(c) = c_reps.iter().find(|c| c.labels == pair) else {
            return Err(StageError::bad_input(
                "control",
                format!(
                    "no replicate {} to pair with treatment replicate {}",
                    replicate_name("control", &pair),
                    replicate_name("treatment", &t.labels)
                ),
            ));
        };
        let (mt, mc) = (Moments::of(&t.series.values), Moments::of(&c.series.values));
        let shift = (mt.mean - mc.mean) / mc.std;
        let w = welch(&t.series.values, &c.series.values);
        let (low, high) = match w {
            Some(w) => {
                let half = student_quantile(q, w.df) * w.se / mc.std;
                (shift - half, shift + half)
            }
            None => (f64::NAN, f64::NAN),
        };
        let mw = mann_whitney(&t.series.values, &c.series.values);
        let group: BTreeMap<String, String> =
            group_axes.iter().map(|a| (a.clone(), t.labels[a].clone())).collect();
        let row = Row {
            treatment_row: Some(t.row),
            labels: t.labels.clone(),
            group: group.clone(),
            replicates: 1,
            n: Some((mt.n as u64, mc.n as u64)),
            nan: Some((t.series.nan_count, c.series.nan_count)),
            means: Some((mt.mean, mc.mean)),
            stds: Some((mt.std, mc.std)),
            shift,
            low,
            high,
            welch: w.map(|w| (w.t, w.df, w.p)),
            mann_whitney: mw.map(|m| (m.u, m.p)),
            favors: shift * sign > 0.0,
            sign_test_p: None,
        };
        match groups.iter_mut().find(|(g, _)| *g == group) {
            Some((_, rows)) => rows.push(row),
            None => groups.push((group, vec![row])),
        }
    }
    let mut rows = Vec::new();
    for (group, reps) in groups {
        let shifts: Vec<f64> = reps.iter().map(|r| r.shift).filter(|s| s.is_finite()).collect();
        let pooled = if shifts.is_empty() {
            f64::NAN
        } else {
            shifts.iter().sum::<f64>() / shifts.len() as f64
        };
        let (low, high) = if shifts.is_empty() {
            (f64::NAN, f64::NAN)
        } else {
            bootstrap_interval(&shifts, p.bootstrap as usize, seed, p.confidence)
        };
        let moved: Vec<&f64> = shifts.iter().filter(|s| **s != 0.0).collect();
        let favoring = moved.iter().filter(|s| **s * sign > 0.0).count();
        let labels = group.clone();
        let n = reps.len() as u32;
        rows.extend(reps);
        rows.push(Row {
            treatment_row: None,
            labels,
            group,
            replicates: n,
            n: None,
            nan: None,
            means: None,
            stds: None,
            shift: pooled,
            low,
            high,
            welch: None,
            mann_whitney: None,
            favors: pooled * sign > 0.0,
            sign_test_p: Some(sign_test(favoring, moved.len())),
        });
    }
    let axis_columns = t_axes.iter().filter_map(|a| treatment.column_by_name(a).cloned()).collect();
    Ok(Comparison {
        axes: t_axes,
        group_axes,
        axis_columns,
        rows,
        objective: p.objective,
        confidence: p.confidence,
        bootstrap: p.bootstrap,
        seed,
    })
}

impl Comparison {
    /// The output table (see the port's doc); NaN statistics are written as nulls.
    fn table(&self) -> Result<RecordBatch, StageError> {
        let n = self.rows.len();
        let mut fields = Vec::new();
        let mut columns: Vec<ArrayRef> = Vec::new();
        for (axis, column) in self.axes.iter().zip(&self.axis_columns) {
            let in_group = self.group_axes.contains(axis);
            // Pooled rows keep the group's axis values (from any of its replicates).
            let indices: UInt32Array = self
                .rows
                .iter()
                .enumerate()
                .map(|(i, r)| match r.treatment_row {
                    Some(row) => Some(row as u32),
                    None if in_group => self.rows[..i]
                        .iter()
                        .rev()
                        .find(|o| o.group == r.group)
                        .and_then(|o| o.treatment_row)
                        .map(|row| row as u32),
                    None => None,
                })
                .collect();
            let taken = take(column.as_ref(), &indices, None).map_err(StageError::other)?;
            fields.push(Field::new(axis, column.data_type().clone(), true));
            columns.push(taken);
        }
        let opt = |f: &dyn Fn(&Row) -> Option<f64>| -> ArrayRef {
            Arc::new(Float64Array::from_iter(
                self.rows.iter().map(|r| f(r).filter(|v| v.is_finite())),
            ))
        };
        let count = |f: &dyn Fn(&Row) -> Option<u64>| -> ArrayRef {
            Arc::new(UInt64Array::from_iter(self.rows.iter().map(f)))
        };
        let mut add = |name: &str, column: ArrayRef| {
            fields.push(Field::new(name, column.data_type().clone(), true));
            columns.push(column);
        };
        let kind: StringArray = self
            .rows
            .iter()
            .map(|r| Some(if r.treatment_row.is_some() { "replicate" } else { "pooled" }))
            .collect();
        add("row", Arc::new(kind));
        add(
            "replicates",
            Arc::new(UInt32Array::from_iter_values(self.rows.iter().map(|r| r.replicates))),
        );
        add("n_treatment", count(&|r| r.n.map(|n| n.0)));
        add("n_control", count(&|r| r.n.map(|n| n.1)));
        add("nan_treatment", count(&|r| r.nan.map(|n| n.0)));
        add("nan_control", count(&|r| r.nan.map(|n| n.1)));
        add("mean_treatment", opt(&|r| r.means.map(|m| m.0)));
        add("mean_control", opt(&|r| r.means.map(|m| m.1)));
        add("std_treatment", opt(&|r| r.stds.map(|m| m.0)));
        add("std_control", opt(&|r| r.stds.map(|m| m.1)));
        add("shift_std", opt(&|r| Some(r.shift)));
        add("shift_low", opt(&|r| Some(r.low)));
        add("shift_high", opt(&|r| Some(r.high)));
        add("welch_t", opt(&|r| r.welch.map(|w| w.0)));
        add("welch_df", opt(&|r| r.welch.map(|w| w.1)));
        add("welch_p", opt(&|r| r.welch.map(|w| w.2)));
        add("mannwhitney_u", opt(&|r| r.mann_whitney.map(|m| m.0)));
        add("mannwhitney_p", opt(&|r| r.mann_whitney.map(|m| m.1)));
        add(
            "favors_treatment",
            Arc::new(BooleanArray::from_iter(
                self.rows.iter().map(|r| r.shift.is_finite().then_some(r.favors)),
            )),
        );
        add("sign_test_p", opt(&|r| r.sign_test_p));
        let metadata = std::collections::HashMap::from([
            ("objective".to_string(), format!("{:?}", self.objective).to_lowercase()),
            ("confidence".to_string(), self.confidence.to_string()),
            ("bootstrap".to_string(), self.bootstrap.to_string()),
            ("seed".to_string(), self.seed.to_string()),
            (
                "std".to_string(),
                "sample standard deviation (divisor n - 1); shift_std = (mean_treatment - mean_control) / std_control".to_string(),
            ),
        ]);
        let schema = Arc::new(Schema::new_with_metadata(fields, metadata));
        debug_assert!(columns.iter().all(|c| c.len() == n));
        RecordBatch::try_new(schema, columns).map_err(StageError::other)
    }
}
