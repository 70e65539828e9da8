//! The forest plot of `compare`: one row per replicate with its interval, each group's pooled
//! estimate below its replicates (a diamond spanning the bootstrap interval), zero marked, and
//! the side the objective favors named. Drawn once for PNG and once for SVG.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{CompareParams, Comparison, Objective};
use crate::figure::{fitted_size, format_tick, Drawing};

const REPLICATE: RGBColor = RGBColor(31, 119, 180);
const POOLED: RGBColor = RGBColor(20, 20, 20);
const ZERO: RGBColor = RGBColor(150, 150, 150);

enum Line {
    Header(String),
    Replicate { label: String, shift: f64, low: f64, high: f64 },
    Pooled { label: String, shift: f64, low: f64, high: f64 },
}

/// Everything the figure shows, independent of the backend.
pub(super) struct Forest {
    title: String,
    xlabel: String,
    favored: String,
    width: u32,
    lines: Vec<Line>,
    minimize: bool,
}

const ROW: u32 = 30;
const TOP: u32 = 70;
const BOTTOM: u32 = 110;

impl Forest {
    pub fn new(p: &CompareParams, c: &Comparison) -> Self {
        let mut lines = Vec::new();
        let mut current: Option<&std::collections::BTreeMap<String, String>> = None;
        for r in &c.rows {
            if !c.group_axes.is_empty() && current != Some(&r.group) {
                let parts: Vec<String> = r.group.iter().map(|(k, v)| format!("{k}={v}")).collect();
                lines.push(Line::Header(parts.join(", ")));
                current = Some(&r.group);
            }
            if r.treatment_row.is_some() {
                let parts: Vec<String> = r
                    .labels
                    .iter()
                    .filter(|(k, _)| !c.group_axes.contains(k))
                    .map(|(k, v)| format!("{k}={v}"))
                    .collect();
                let label =
                    if parts.is_empty() { "replicate".to_string() } else { parts.join(", ") };
                lines.push(Line::Replicate { label, shift: r.shift, low: r.low, high: r.high });
            } else {
                let label = format!(
                    "pooled, {} replicate{} (sign test p = {})",
                    r.replicates,
                    if r.replicates == 1 { "" } else { "s" },
                    r.sign_test_p.map(short).unwrap_or_default()
                );
                lines.push(Line::Pooled { label, shift: r.shift, low: r.low, high: r.high });
            }
        }
        let percent = (c.confidence * 100.0).round();
        Self {
            title: if p.title.is_empty() {
                format!("{} vs {}", p.treatment_label, p.control_label)
            } else {
                p.title.clone()
            },
            xlabel: format!(
                "shift of the mean in {} standard deviations ({percent}% intervals)",
                p.control_label
            ),
            favored: format!("favors {}", p.treatment_label),
            width: p.width,
            lines,
            minimize: c.objective == Objective::Minimize,
        }
    }

    /// The x range: every finite interval end and zero, padded by a tenth.
    fn x_range(&self) -> (f64, f64) {
        let mut lo: f64 = 0.0;
        let mut hi: f64 = 0.0;
        for l in &self.lines {
            if let Line::Replicate { shift, low, high, .. }
            | Line::Pooled { shift, low, high, .. } = l
            {
                for v in [*shift, *low, *high] {
                    if v.is_finite() {
                        lo = lo.min(v);
                        hi = hi.max(v);
                    }
                }
            }
        }
        if hi - lo <= 0.0 {
            return (-1.0, 1.0);
        }
        let pad = (hi - lo) * 0.1;
        (lo - pad, hi + pad)
    }
}

impl Drawing for Forest {
    fn size(&self) -> (u32, u32) {
        (self.width, TOP + BOTTOM + ROW * self.lines.len().max(1) as u32)
    }

    fn paint<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let rows = self.lines.len().max(1) as f64;
        let (lo, hi) = self.x_range();
        let label_area = (self.width as f64 * 0.34) as i32;
        let value_area = (self.width as f64 * 0.2) as i32;
        let title = fitted_size(root, &self.title, 22.0, 12.0, self.width as f64 - 28.0);
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, ("sans-serif", title))
            .margin(14)
            .x_label_area_size(76)
            .y_label_area_size(label_area)
            .right_y_label_area_size(value_area)
            .build_cartesian_2d(lo..hi, 0.0..rows)?;
        // A tick at a rounding error's distance from zero reads as zero, not "-0.0".
        let ticks = |v: &f64| {
            let v = if v.abs() < (hi - lo) * 1e-9 { 0.0 } else { *v };
            format_tick(v, hi - lo)
        };
        chart
            .configure_mesh()
            .disable_y_mesh()
            .disable_y_axis()
            .light_line_style(RGBColor(238, 238, 238))
            .bold_line_style(RGBColor(220, 220, 220))
            .x_labels(8)
            .x_label_formatter(&ticks)
            .x_desc(self.xlabel.as_str())
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .draw()?;
        chart.draw_series(DashedLineSeries::new(
            [(0.0, 0.0), (0.0, rows)],
            8,
            5,
            ZERO.stroke_width(2),
        ))?;
        let y_of = |i: usize| rows - i as f64 - 0.5;
        for (i, line) in self.lines.iter().enumerate() {
            let y = y_of(i);
            let mut value = None;
            let (label, bold) = match line {
                Line::Header(l) => (l.as_str(), true),
                Line::Replicate { label, shift, low, high } => {
                    if low.is_finite() && high.is_finite() {
                        chart.draw_series(LineSeries::new(
                            [(*low, y), (*high, y)],
                            REPLICATE.stroke_width(2),
                        ))?;
                    }
                    if shift.is_finite() {
                        chart.draw_series([Circle::new((*shift, y), 5, REPLICATE.filled())])?;
                    }
                    value = Some(interval_text(*shift, *low, *high));
                    (label.as_str(), false)
                }
                Line::Pooled { label, shift, low, high } => {
                    if shift.is_finite() && low.is_finite() && high.is_finite() {
                        let d = 0.32;
                        chart.draw_series([Polygon::new(
                            vec![(*low, y), (*shift, y + d), (*high, y), (*shift, y - d)],
                            POOLED.filled(),
                        )])?;
                    }
                    value = Some(interval_text(*shift, *low, *high));
                    (label.as_str(), true)
                }
            };
            let (px, py) = chart.backend_coord(&(lo, y));
            let color = if bold { POOLED } else { RGBColor(60, 60, 60) };
            let style = TextStyle::from(("sans-serif", if bold { 15 } else { 14 }).into_font())
                .color(&color);
            let (w, h) = root.estimate_text_size(label, &style)?;
            let x = (px - 10 - w as i32).max(4);
            root.draw(&Text::new(label.to_string(), (x, py - h as i32 / 2), style.clone()))?;
            if let Some(value) = value {
                let (right, _) = chart.backend_coord(&(hi, y));
                root.draw(&Text::new(value, (right + 10, py - h as i32 / 2), style))?;
            }
        }
        // Which side the objective favors, under the axis.
        let (zero_x, base_y) = chart.backend_coord(&(0.0, 0.0));
        let arrow = if self.minimize {
            format!("← {}", self.favored)
        } else {
            format!("{} →", self.favored)
        };
        let style = TextStyle::from(("sans-serif", 13).into_font()).color(&RGBColor(90, 90, 90));
        let (w, _) = root.estimate_text_size(&arrow, &style)?;
        let x = if self.minimize { zero_x - 8 - w as i32 } else { zero_x + 8 };
        root.draw(&Text::new(arrow, (x, base_y + 30), style))?;
        Ok(())
    }
}

/// "−0.15 [−0.51, 0.21]" beside a row.
fn interval_text(shift: f64, low: f64, high: f64) -> String {
    let f = |v: f64| if v.is_finite() { format!("{v:.2}") } else { "–".to_string() };
    format!("{} [{}, {}]", f(shift), f(low), f(high))
}

/// A p-value in a label: three significant digits.
fn short(p: f64) -> String {
    if p >= 0.001 {
        format!("{p:.3}")
    } else {
        format!("{p:.2e}")
    }
}
