//! The curves figure: SSIM and PSNR per predicted step (the seed's figures 4 and 7), probe
//! `true`, one row of two panels (SSIM left, PSNR right) per split, one line per model with a
//! marker at every step; `identity` is dashed and gray. A legend of the models sits above the
//! panels. Non-finite values (an infinite PSNR where every prediction was exact) leave gaps.

use std::collections::{BTreeMap, BTreeSet};

use engine::StageError;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::VideoFiguresParams;
use crate::figure::{format_tick, series_color, Drawing};
use crate::video::metrics::MetricRow;

pub const WIDTH: u32 = 1100;
pub const PANEL_HEIGHT: u32 = 360;
/// The identity baseline's name in the metrics and its color.
pub const IDENTITY: &str = "identity";
pub const IDENTITY_COLOR: RGBColor = RGBColor(127, 127, 127);

struct Line {
    color: RGBColor,
    dashed: bool,
    /// Runs of finite (step, value) points.
    runs: Vec<Vec<(f64, f64)>>,
}

struct Panel {
    title: String,
    y_label: &'static str,
    y: (f64, f64),
    lines: Vec<Line>,
}

/// Everything the curves figure shows, independent of the backend.
pub struct Curves {
    title: String,
    legend: Vec<(String, RGBColor, bool)>,
    x: (f64, f64),
    /// Two panels per split, row by row.
    panels: Vec<Panel>,
}

/// (model, split) → step → (ssim, psnr).
type Table<'a> = BTreeMap<(&'a str, &'a str), BTreeMap<u16, (f64, f64)>>;

impl Curves {
    /// The curves of the probe-`true` rows of `metrics` (of `params.split`, when set).
    pub fn new(metrics: &[MetricRow], params: &VideoFiguresParams) -> Result<Curves, StageError> {
        let bad = |message: String| StageError::bad_input("metrics", message);
        let mut table: Table = BTreeMap::new();
        for r in metrics.iter().filter(|r| r.probe == "true") {
            if params.split.as_ref().is_some_and(|s| s != &r.split) {
                continue;
            }
            let series = table.entry((r.model.as_str(), r.split.as_str())).or_default();
            if series.insert(r.step, (r.ssim, r.psnr)).is_some() {
                return Err(bad(format!(
                    "two rows for model `{}`, probe `true`, split `{}`, step {}",
                    r.model, r.split, r.step
                )));
            }
        }
        if table.is_empty() {
            let splits: BTreeSet<&str> = metrics.iter().map(|r| r.split.as_str()).collect();
            let which =
                params.split.as_ref().map(|s| format!(" of split `{s}`")).unwrap_or_default();
            return Err(bad(format!(
                "no rows of probe `true`{which} (splits: {}): no curves to draw",
                splits.into_iter().collect::<Vec<_>>().join(", ")
            )));
        }
        // Models in name order, identity last; each keeps its color in every panel.
        let mut models: Vec<&str> =
            table.keys().map(|k| k.0).collect::<BTreeSet<_>>().into_iter().collect();
        models.sort_by_key(|&m| m == IDENTITY);
        let style = |i: usize, m: &str| {
            if m == IDENTITY {
                (IDENTITY_COLOR, true)
            } else {
                (series_color(i), false)
            }
        };
        let splits: BTreeSet<&str> = table.keys().map(|k| k.1).collect();
        let mut panels = Vec::new();
        for split in &splits {
            for (metric, y_label) in [("SSIM", "SSIM"), ("PSNR", "PSNR (dB)")] {
                let lines: Vec<Line> = models
                    .iter()
                    .enumerate()
                    .filter_map(|(i, &m)| {
                        let series = table.get(&(m, *split))?;
                        let values = series.iter().map(|(&step, &(ssim, psnr))| {
                            (f64::from(step), if metric == "SSIM" { ssim } else { psnr })
                        });
                        let (color, dashed) = style(i, m);
                        Some(Line { color, dashed, runs: runs(values) })
                    })
                    .collect();
                let y = span(lines.iter().flat_map(|l| l.runs.iter().flatten().map(|p| p.1)));
                let title = format!("{metric} per step, {split}");
                panels.push(Panel { title, y_label, y, lines });
            }
        }
        let steps = table.values().flat_map(|s| s.keys().copied());
        let (lo, hi) = steps.fold((u16::MAX, 0), |(lo, hi), s| (lo.min(s), hi.max(s)));
        let x = (f64::from(lo) - 0.25, f64::from(hi) + 0.25);
        let legend = models
            .iter()
            .enumerate()
            .map(|(i, &m)| {
                let (color, dashed) = style(i, m);
                (m.to_string(), color, dashed)
            })
            .collect();
        Ok(Curves { title: params.title.clone(), legend, x, panels })
    }

    fn header_height(&self) -> u32 {
        let title = if self.title.is_empty() { 0 } else { 36 };
        title + 10 + 24 * self.legend_layout().1 as u32
    }

    /// The legend entries' (x, row) and the number of rows.
    fn legend_layout(&self) -> (Vec<(i32, usize)>, usize) {
        crate::fonts::register();
        let font = FontDesc::new(FontFamily::SansSerif, 14.0, FontStyle::Normal);
        let text_width = |t: &str| font.box_size(t).map_or(t.len() as i32 * 8, |(w, _)| w as i32);
        let (left, right) = (84, WIDTH as i32 - 24);
        let (mut x, mut row) = (left, 0usize);
        let mut entries = Vec::new();
        for (label, _, _) in &self.legend {
            let w = 32 + text_width(label);
            if x > left && x + w > right {
                row += 1;
                x = left;
            }
            entries.push((x, row));
            x += w + 22;
        }
        (entries, row + 1)
    }

    fn draw_header<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let mut y = 8;
        if !self.title.is_empty() {
            let style = TextStyle::from(("sans-serif", 22.0).into_font())
                .pos(Pos::new(HPos::Center, VPos::Top));
            area.draw(&Text::new(self.title.as_str(), (WIDTH as i32 / 2, y), style))?;
            y += 36;
        }
        let font = TextStyle::from(("sans-serif", 14.0).into_font());
        for ((label, color, dashed), (x, row)) in self.legend.iter().zip(self.legend_layout().0) {
            let top = y + row as i32 * 24;
            let mid = top + 8;
            let style = color.stroke_width(3);
            if *dashed {
                area.draw(&PathElement::new(vec![(x, mid), (x + 10, mid)], style))?;
                area.draw(&PathElement::new(vec![(x + 16, mid), (x + 26, mid)], style))?;
            } else {
                area.draw(&PathElement::new(vec![(x, mid), (x + 26, mid)], style))?;
            }
            area.draw(&Text::new(label.as_str(), (x + 32, top), font.clone()))?;
        }
        Ok(())
    }
}

impl Drawing for Curves {
    fn size(&self) -> (u32, u32) {
        let rows = self.panels.len().div_ceil(2) as u32;
        (WIDTH, self.header_height() + PANEL_HEIGHT * rows)
    }

    fn paint<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let (header, body) = root.split_vertically(self.header_height());
        self.draw_header(&header)?;
        let areas = body.split_evenly((self.panels.len().div_ceil(2), 2));
        let (x0, x1) = self.x;
        for (area, panel) in areas.iter().zip(&self.panels) {
            let (y0, y1) = panel.y;
            let mut chart = ChartBuilder::on(area)
                .margin_left(12)
                .margin_right(24)
                .margin_top(4)
                .margin_bottom(4)
                .caption(&panel.title, ("sans-serif", 16.0))
                .x_label_area_size(46)
                .y_label_area_size(64)
                .build_cartesian_2d(x0..x1, y0..y1)?;
            let x_ticks = |v: &f64| {
                if (v - v.round()).abs() < 1e-6 {
                    format!("{}", v.round() as i64)
                } else {
                    String::new()
                }
            };
            let y_ticks = |v: &f64| format_tick(*v, y1 - y0);
            chart
                .configure_mesh()
                .light_line_style(RGBColor(240, 240, 240))
                .bold_line_style(RGBColor(220, 220, 220))
                .x_labels(((x1 - x0).ceil() as usize + 1).min(20))
                .y_labels(6)
                .x_label_formatter(&x_ticks)
                .y_label_formatter(&y_ticks)
                .label_style(("sans-serif", 13.0))
                .axis_desc_style(("sans-serif", 14.0))
                .x_desc("step")
                .y_desc(panel.y_label)
                .draw()?;
            for line in &panel.lines {
                for run in &line.runs {
                    draw_run(&mut chart, run, line.color, line.dashed)?;
                }
            }
        }
        Ok(())
    }
}

fn draw_run<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    points: &[(f64, f64)],
    color: RGBColor,
    dashed: bool,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let style = color.stroke_width(2);
    if points.len() > 1 {
        if dashed {
            chart.draw_series(DashedLineSeries::new(points.to_vec(), 7, 4, style))?;
        } else {
            chart.draw_series(LineSeries::new(points.to_vec(), style))?;
        }
    }
    chart.draw_series(points.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
    Ok(())
}

/// `points` broken into runs of finite values.
fn runs(points: impl Iterator<Item = (f64, f64)>) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut current = Vec::new();
    for (x, y) in points {
        if y.is_finite() {
            current.push((x, y));
        } else if !current.is_empty() {
            out.push(std::mem::take(&mut current));
        }
    }
    if !current.is_empty() {
        out.push(current);
    }
    out
}

/// The range of `values` with 5% of room above and below; a constant still gets a height.
fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) =
        values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    if hi - lo <= f64::EPSILON * hi.abs().max(1.0) {
        let half = if lo == 0.0 { 0.5 } else { lo.abs() * 0.05 };
        return (lo - half, hi + half);
    }
    let margin = 0.05 * (hi - lo);
    (lo - margin, hi + margin)
}
