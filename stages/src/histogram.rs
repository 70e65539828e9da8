//! The `histogram` stage kind: overlaid histograms of named series of scores, like the paper's
//! figures 3 and 6. Every series is binned on the same edges (numpy's binning, see `series`);
//! the figure draws each as a semi-transparent step histogram in its own color, marks its mean
//! with a dashed vertical line and names both in the legend. Outputs the figure as PNG and SVG
//! and the numbers behind it as the `bins` table.
//!
//! The mean marked is the mean of all the series' finite scores, also those outside an explicit
//! `range` (it is the `mean` of `summary`); counts and densities only cover values inside it.
//! A density is `count / (n_in_range · bin width)`, so that each series integrates to 1 over the
//! range (numpy's `density=True`), and 0 when none of its values is in range.

mod draw;

use std::collections::BTreeMap;
use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, Int64Array, StringArray};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifacts::{BINS, FIGURE, SCORES, SVG};
use crate::figure::Drawing;
use crate::series::{read_series, Bins, Series};

/// The `histogram` kind.
pub struct Histogram;

/// The `with:` block of `histogram`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct HistogramParams {
    /// Number of equal-width bins, shared by every series.
    pub bins: u32,
    /// `[lo, hi]` covered by the bins; values outside are not counted. Default: from the
    /// smallest to the largest score of all series.
    pub range: Option<[f64; 2]>,
    /// Title above the plot; empty for none.
    pub title: String,
    /// Label of the horizontal axis.
    pub xlabel: String,
    /// Plot densities (each series integrates to 1) instead of counts.
    pub density: bool,
    /// Figure width in pixels.
    pub width: u32,
    /// Figure height in pixels.
    pub height: u32,
    /// Series drawn first (and listed first in the legend), in this order; the others follow in
    /// name order.
    pub order: Vec<String>,
    /// Legend labels by series name, e.g. `{ pg: "policy gradient" }`; default: the name.
    pub labels: BTreeMap<String, String>,
}

impl Default for HistogramParams {
    fn default() -> Self {
        Self {
            bins: 30,
            range: None,
            title: String::new(),
            xlabel: "score".to_string(),
            density: false,
            width: 960,
            height: 600,
            order: Vec::new(),
            labels: BTreeMap::new(),
        }
    }
}

/// Bounds of `bins`, `width` and `height`.
const MAX_BINS: u32 = 10_000;
const MIN_SIDE: u32 = 240;
const MAX_SIDE: u32 = 8192;

impl StageKind for Histogram {
    type Params = HistogramParams;
    const KIND: &'static str = "histogram";
    const VERSION: u32 = 1;
    const DOC: &'static str = "overlaid histograms of named series of scores on shared bins, \
        with each series' mean marked (PNG and SVG) and the bin counts as a table";
    const INPUTS: &'static [Port] = &[Port::variadic(
        "series",
        SCORES,
        "any number of scores tables; the name each is connected under labels its series",
    )];
    const OUTPUTS: &'static [Port] = &[
        Port::new("figure", FIGURE, "the histograms as PNG"),
        Port::new("svg", SVG, "the same figure as SVG"),
        Port::new(
            "bins",
            BINS,
            "one row per series and bin: series, bin_lo, bin_hi, count, density",
        ),
    ];

    fn validate(params: &HistogramParams) -> Result<(), ParamError> {
        if !(1..=MAX_BINS).contains(&params.bins) {
            return Err(ParamError::new("bins", format!("must be between 1 and {MAX_BINS}")));
        }
        if let Some([lo, hi]) = params.range {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(ParamError::new(
                    "range",
                    format!("must be [lo, hi] with finite lo < hi, got [{lo}, {hi}]"),
                ));
            }
        }
        for (name, value) in [("width", params.width), ("height", params.height)] {
            if !(MIN_SIDE..=MAX_SIDE).contains(&value) {
                return Err(ParamError::new(
                    name,
                    format!("must be between {MIN_SIDE} and {MAX_SIDE} pixels, got {value}"),
                ));
            }
        }
        Ok(())
    }

    fn run(params: &HistogramParams, ctx: &Context) -> Result<Outputs, StageError> {
        let series = read_series(ctx, &params.order, "score")?;
        if let Some(name) = params.labels.keys().find(|k| !series.iter().any(|s| &s.name == *k)) {
            let all: Vec<_> = series.iter().map(|s| s.name.as_str()).collect();
            return Err(StageError::failed(format!(
                "`labels` names series `{name}`, which is not connected (connected: {})",
                all.join(", ")
            )));
        }
        let bins = shared_bins(&series, params);
        let histograms: Vec<SeriesHistogram> =
            series.iter().map(|s| SeriesHistogram::of(s, &bins)).collect();
        let figure = draw::Figure::new(params, &bins, &series, &histograms);
        let png = figure.png()?;
        let svg = figure.svg()?;
        let table = bins_table(&series, &bins, &histograms).map_err(StageError::other)?;
        Ok(Outputs::from([
            ("figure".to_string(), Artifact::File(png)),
            ("svg".to_string(), Artifact::File(svg.into_bytes())),
            ("bins".to_string(), Artifact::Table(table)),
        ]))
    }
}

/// The bins every series shares: the `range` parameter, or the span of all scores.
fn shared_bins(series: &[Series], params: &HistogramParams) -> Bins {
    let count = params.bins as usize;
    match params.range {
        Some([lo, hi]) => Bins::new(lo, hi, count),
        None => {
            let (lo, hi) = series
                .iter()
                .map(Series::min_max)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (a, b)| {
                    (lo.min(a), hi.max(b))
                });
            Bins::spanning(lo, hi, count)
        }
    }
}

/// One series on the shared bins.
#[derive(Clone, Debug, PartialEq)]
struct SeriesHistogram {
    counts: Vec<u64>,
    density: Vec<f64>,
    /// The mean of all finite scores, in range or not.
    mean: f64,
}

impl SeriesHistogram {
    fn of(series: &Series, bins: &Bins) -> Self {
        let counts = bins.counts(&series.values);
        let in_range: u64 = counts.iter().sum();
        let density = (0..bins.count)
            .map(|i| {
                let width = bins.edge(i + 1) - bins.edge(i);
                if in_range == 0 {
                    0.0
                } else {
                    counts[i] as f64 / (in_range as f64 * width)
                }
            })
            .collect();
        Self { counts, density, mean: series.mean() }
    }
}

/// The `bins` table: one row per series and bin, series in figure order.
fn bins_table(
    series: &[Series],
    bins: &Bins,
    histograms: &[SeriesHistogram],
) -> Result<RecordBatch, arrow::error::ArrowError> {
    let rows = series.len() * bins.count;
    let mut names = Vec::with_capacity(rows);
    let (mut lo, mut hi) = (Vec::with_capacity(rows), Vec::with_capacity(rows));
    let (mut count, mut density) = (Vec::with_capacity(rows), Vec::with_capacity(rows));
    for (s, h) in series.iter().zip(histograms) {
        for i in 0..bins.count {
            names.push(s.name.as_str());
            lo.push(bins.edge(i));
            hi.push(bins.edge(i + 1));
            count.push(h.counts[i] as i64);
            density.push(h.density[i]);
        }
    }
    let schema = Schema::new(vec![
        Field::new("series", DataType::Utf8, false),
        Field::new("bin_lo", DataType::Float64, false),
        Field::new("bin_hi", DataType::Float64, false),
        Field::new("count", DataType::Int64, false),
        Field::new("density", DataType::Float64, false),
    ]);
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(names)),
        Arc::new(Float64Array::from(lo)),
        Arc::new(Float64Array::from(hi)),
        Arc::new(Int64Array::from(count)),
        Arc::new(Float64Array::from(density)),
    ];
    RecordBatch::try_new(Arc::new(schema), columns)
}

#[cfg(test)]
mod tests;
