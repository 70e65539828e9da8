//! The training-curves figure: which panels and curves the logs give ([`Figure::new`]) and
//! drawing them with plotters, once for PNG and once for SVG, from the same description.

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{moving_average, Log, TrainingCurvesParams, BOOLEAN_WINDOW};
use crate::figure::{format_tick, series_color, Drawing};
use engine::StageError;

/// Columns with a panel of their own design; every other column gets a plain panel.
const KNOWN: [&str; 7] =
    ["loss_d", "loss_g", "d_real", "d_fake", "quality_mean", "quality_std", "d_updated"];

/// Opacity of the values as logged behind their moving average, and of the ± std band.
const RAW_ALPHA: f64 = 0.25;
const BAND_ALPHA: f64 = 0.18;

/// A polyline broken where values are missing: each segment is a run of present points.
type Segments = Vec<Vec<(f64, f64)>>;

struct Curve {
    color: RGBColor,
    dashed: bool,
    /// The values as logged, drawn faint behind `main` when it is a moving average.
    raw: Option<Segments>,
    main: Segments,
}

/// A mean ± std band: runs of (x, low, high).
struct Band {
    color: RGBColor,
    runs: Vec<Vec<(f64, f64, f64)>>,
}

struct Panel {
    title: String,
    y: (f64, f64),
    curves: Vec<Curve>,
    bands: Vec<Band>,
}

/// Legend entries' positions (x, row), the note's row and the number of rows.
struct HeaderLayout {
    entries: Vec<(i32, usize)>,
    note_row: usize,
    rows: usize,
}

/// Everything the figure shows, independent of the backend.
pub struct Figure {
    title: String,
    note: String,
    width: u32,
    panel_height: u32,
    legend: Vec<(String, RGBColor)>,
    x: (f64, f64),
    panels: Vec<Panel>,
}

impl Figure {
    /// The figure of `logs` (in drawing order). An error when no log has a column to draw.
    pub fn new(logs: Vec<Log>, params: &TrainingCurvesParams) -> Result<Figure, StageError> {
        let window = params.moving_average as usize;
        let colors: Vec<RGBColor> = (0..logs.len()).map(series_color).collect();
        let mut panels = Vec::new();
        let simple = |title: &str, column: &str| -> Option<Panel> {
            let curves = logs
                .iter()
                .zip(&colors)
                .filter_map(|(log, &color)| curve(log, column, color, false, window))
                .collect();
            Panel::of(title.to_string(), curves, Vec::new(), None)
        };
        panels.extend(simple("discriminator loss", "loss_d"));
        panels.extend(simple("generator loss", "loss_g"));
        let d_outputs = logs
            .iter()
            .zip(&colors)
            .flat_map(|(log, &color)| {
                [
                    curve(log, "d_real", color, false, window),
                    curve(log, "d_fake", color, true, window),
                ]
            })
            .flatten()
            .collect();
        panels.extend(Panel::of(
            "mean D output (solid: real batch, dashed: generated batch)".into(),
            d_outputs,
            Vec::new(),
            Some((0.0, 1.0)),
        ));
        let quality: Vec<Curve> = logs
            .iter()
            .zip(&colors)
            .filter_map(|(log, &color)| curve(log, "quality_mean", color, false, window))
            .collect();
        let bands: Vec<Band> =
            logs.iter().zip(&colors).filter_map(|(log, &color)| band(log, color, window)).collect();
        let quality_title =
            if bands.is_empty() { "batch quality (mean)" } else { "batch quality (mean ± std)" };
        panels.extend(Panel::of(quality_title.into(), quality, bands, None));
        let updates = logs
            .iter()
            .zip(&colors)
            .filter_map(|(log, &color)| curve(log, "d_updated", color, false, window))
            .collect();
        let share_window = if window > 1 { window } else { BOOLEAN_WINDOW as usize };
        panels.extend(Panel::of(
            format!("share of iterations that updated D (last {share_window})"),
            updates,
            Vec::new(),
            Some((0.0, 1.0)),
        ));
        for name in other_columns(&logs) {
            let curves: Vec<Curve> = logs
                .iter()
                .zip(&colors)
                .filter_map(|(log, &color)| curve(log, &name, color, false, window))
                .collect();
            let boolean = logs.iter().any(|l| l.column(&name).is_some_and(|c| c.boolean));
            let title = if boolean {
                format!("{name} (share of the last {share_window})")
            } else {
                column_title(&name)
            };
            panels.extend(Panel::of(title, curves, Vec::new(), boolean.then_some((0.0, 1.0))));
        }
        if panels.is_empty() {
            let names: Vec<&str> = logs.iter().map(|l| l.name.as_str()).collect();
            return Err(StageError::failed(format!(
                "no log has a value to draw ({}): every column is missing, null or non-finite",
                names.join(", ")
            )));
        }
        let x = span(logs.iter().flat_map(|l| l.iterations.iter().copied()), false);
        let legend = logs
            .iter()
            .zip(&colors)
            .map(|(log, &color)| {
                let label = params.labels.get(&log.name).unwrap_or(&log.name);
                let rows = log.iterations.len();
                (format!("{label} ({rows} iterations)"), color)
            })
            .collect();
        let note = if window > 1 {
            format!("moving average over {window} iterations (faint: as logged)")
        } else {
            String::new()
        };
        Ok(Figure {
            title: params.title.clone(),
            note,
            width: params.width,
            panel_height: params.panel_height,
            legend,
            x,
            panels,
        })
    }

    /// The number of panels.
    pub fn panels(&self) -> usize {
        self.panels.len()
    }

    fn scale(&self) -> f64 {
        f64::from(self.width) / 960.0
    }

    fn header_height(&self) -> u32 {
        let title = if self.title.is_empty() { 0.0 } else { 36.0 };
        let rows = self.header_layout().rows as f64;
        ((title + 10.0 + 24.0 * rows) * self.scale()).round() as u32
    }

    /// Where the legend entries and the note go: rows of entries as wide as the figure allows,
    /// the note at the right end of the last row when it fits there, else on a row of its own.
    fn header_layout(&self) -> HeaderLayout {
        crate::fonts::register();
        let scale = self.scale();
        let px = |v: f64| (v * scale).round().max(1.0) as i32;
        let font = FontDesc::new(FontFamily::SansSerif, f64::from(px(14.0)), FontStyle::Normal);
        let text_width =
            |t: &str| font.box_size(t).map_or(t.len() as i32 * px(8.0), |(w, _)| w as i32);
        let (left, right) = (px(84.0), self.width as i32 - px(24.0));
        let (mut x, mut row) = (left, 0usize);
        let mut entries = Vec::with_capacity(self.legend.len());
        for (label, _) in &self.legend {
            let w = px(26.0) + px(6.0) + text_width(label);
            if x > left && x + w > right {
                row += 1;
                x = left;
            }
            entries.push((x, row));
            x += w + px(22.0);
        }
        let note_row =
            if self.note.is_empty() || x + text_width(&self.note) <= right { row } else { row + 1 };
        HeaderLayout { entries, note_row, rows: note_row + 1 }
    }

    /// The title, one legend entry per log, and the moving-average note.
    fn draw_header<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        scale: f64,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let px = |v: f64| (v * scale).round().max(1.0);
        let mut y = px(8.0) as i32;
        if !self.title.is_empty() {
            let style = TextStyle::from(("sans-serif", px(22.0)).into_font())
                .pos(Pos::new(HPos::Center, VPos::Top));
            area.draw(&Text::new(self.title.as_str(), (self.width as i32 / 2, y), style))?;
            y += px(36.0) as i32;
        }
        let font = TextStyle::from(("sans-serif", px(14.0)).into_font());
        let layout = self.header_layout();
        let row_y = |row: usize| y + row as i32 * px(24.0) as i32;
        let swatch = px(26.0) as i32;
        for ((label, color), &(x, row)) in self.legend.iter().zip(&layout.entries) {
            let top = row_y(row);
            let mid = top + px(8.0) as i32;
            area.draw(&PathElement::new(
                vec![(x, mid), (x + swatch, mid)],
                color.stroke_width(px(3.0) as u32),
            ))?;
            area.draw(&Text::new(
                label.as_str(),
                (x + swatch + px(6.0) as i32, top),
                font.clone(),
            ))?;
        }
        if !self.note.is_empty() {
            let style = font.color(&RGBColor(90, 90, 90)).pos(Pos::new(HPos::Right, VPos::Top));
            let right = self.width as i32 - px(24.0) as i32;
            area.draw(&Text::new(self.note.as_str(), (right, row_y(layout.note_row)), style))?;
        }
        Ok(())
    }
}

impl Drawing for Figure {
    fn size(&self) -> (u32, u32) {
        (self.width, self.header_height() + self.panel_height * self.panels.len() as u32)
    }

    fn paint<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let scale = self.scale();
        let px = |v: f64| (v * scale).round().max(1.0);
        let font = |size: f64| ("sans-serif", px(size));
        let (header, body) = root.split_vertically(self.header_height());
        self.draw_header(&header, scale)?;
        let areas = body.split_evenly((self.panels.len(), 1));
        let (x0, x1) = self.x;
        let stroke = px(2.0) as u32;
        for (i, (area, panel)) in areas.iter().zip(&self.panels).enumerate() {
            let last = i + 1 == self.panels.len();
            let (y0, y1) = panel.y;
            let mut chart = ChartBuilder::on(area)
                .margin_left(px(12.0) as i32)
                .margin_right(px(24.0) as i32)
                .margin_top(px(4.0) as i32)
                .margin_bottom(px(4.0) as i32)
                .caption(&panel.title, font(16.0))
                .x_label_area_size(px(if last { 46.0 } else { 26.0 }) as i32)
                .y_label_area_size(px(72.0) as i32)
                .build_cartesian_2d(x0..x1, y0..y1)?;
            let x_ticks = |v: &f64| format_tick(*v, x1 - x0);
            let y_ticks = |v: &f64| format_tick(*v, y1 - y0);
            let mut mesh = chart.configure_mesh();
            mesh.light_line_style(RGBColor(240, 240, 240))
                .bold_line_style(RGBColor(220, 220, 220))
                .x_labels(10)
                .y_labels(5)
                .x_label_formatter(&x_ticks)
                .y_label_formatter(&y_ticks)
                .label_style(font(13.0))
                .axis_desc_style(font(14.0));
            if last {
                mesh.x_desc("iteration");
            }
            mesh.draw()?;
            for band in &panel.bands {
                let fill = band.color.mix(BAND_ALPHA).filled();
                for run in band.runs.iter().filter(|r| r.len() > 1) {
                    let outline: Vec<(f64, f64)> = run
                        .iter()
                        .map(|&(x, _, hi)| (x, hi))
                        .chain(run.iter().rev().map(|&(x, lo, _)| (x, lo)))
                        .collect();
                    chart.draw_series(std::iter::once(Polygon::new(outline, fill)))?;
                }
            }
            for curve in &panel.curves {
                for segment in curve.raw.iter().flatten() {
                    let style = curve.color.mix(RAW_ALPHA).stroke_width(1);
                    draw_line(&mut chart, segment, style, curve.dashed, scale)?;
                }
            }
            for curve in &panel.curves {
                for segment in &curve.main {
                    let style = curve.color.stroke_width(stroke);
                    draw_line(&mut chart, segment, style, curve.dashed, scale)?;
                }
            }
        }
        Ok(())
    }
}

fn draw_line<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    points: &[(f64, f64)],
    style: ShapeStyle,
    dashed: bool,
    scale: f64,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    if points.len() == 1 {
        chart.draw_series(std::iter::once(Circle::new(points[0], 2, style.filled())))?;
    } else if dashed {
        let (dash, gap) = ((7.0 * scale).round() as i32, (4.0 * scale).round() as i32);
        chart.draw_series(DashedLineSeries::new(
            points.to_vec(),
            dash.max(1),
            gap.max(1),
            style,
        ))?;
    } else {
        chart.draw_series(LineSeries::new(points.to_vec(), style))?;
    }
    Ok(())
}

impl Panel {
    /// A panel of `curves` and `bands`; `None` when there is nothing to draw. `fixed` is the
    /// y range, else it spans what is drawn.
    fn of(
        title: String,
        curves: Vec<Curve>,
        bands: Vec<Band>,
        fixed: Option<(f64, f64)>,
    ) -> Option<Panel> {
        if curves.is_empty() && bands.is_empty() {
            return None;
        }
        let y = fixed.unwrap_or_else(|| {
            let curve_values = curves.iter().flat_map(|c| {
                c.main.iter().chain(c.raw.iter().flatten()).flatten().map(|&(_, y)| y)
            });
            let band_values =
                bands.iter().flat_map(|b| b.runs.iter().flatten().flat_map(|&(_, l, h)| [l, h]));
            span(curve_values.chain(band_values), true)
        });
        Some(Panel { title, y, curves, bands })
    }
}

/// The range of `values`, widened so that a constant still has a height; with `pad`, 5% of
/// room above and below.
fn span(values: impl Iterator<Item = f64>, pad: bool) -> (f64, f64) {
    let (lo, hi) =
        values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    if hi - lo <= f64::EPSILON * hi.abs().max(1.0) {
        let half = if lo == 0.0 { 0.5 } else { lo.abs() * 0.05 };
        return (lo - half, hi + half);
    }
    let margin = if pad { 0.05 * (hi - lo) } else { 0.0 };
    (lo - margin, hi + margin)
}

/// The curve of `column` in `log`, if it has values there.
fn curve(log: &Log, column: &str, color: RGBColor, dashed: bool, window: usize) -> Option<Curve> {
    let c = log.column(column)?;
    if c.boolean {
        let window = if window > 1 { window } else { BOOLEAN_WINDOW as usize };
        let share = moving_average(&c.values, window);
        return Some(Curve { color, dashed, raw: None, main: segments(&log.iterations, &share) });
    }
    if window > 1 {
        let smooth = moving_average(&c.values, window);
        Some(Curve {
            color,
            dashed,
            raw: Some(segments(&log.iterations, &c.values)),
            main: segments(&log.iterations, &smooth),
        })
    } else {
        Some(Curve { color, dashed, raw: None, main: segments(&log.iterations, &c.values) })
    }
}

/// The ± `quality_std` band around `quality_mean` (both moving averages with a window).
fn band(log: &Log, color: RGBColor, window: usize) -> Option<Band> {
    let mean = moving_average(&log.column("quality_mean")?.values, window);
    let std = moving_average(&log.column("quality_std")?.values, window);
    let (mut runs, mut current) = (Vec::new(), Vec::new());
    for ((&x, m), s) in log.iterations.iter().zip(&mean).zip(&std) {
        match (m, s) {
            (Some(m), Some(s)) => current.push((x, m - s, m + s)),
            _ if !current.is_empty() => runs.push(std::mem::take(&mut current)),
            _ => {}
        }
    }
    if !current.is_empty() {
        runs.push(current);
    }
    (!runs.is_empty()).then_some(Band { color, runs })
}

/// `values` against `xs`, broken into runs where values are missing.
fn segments(xs: &[f64], values: &[Option<f64>]) -> Segments {
    let mut out: Segments = Vec::new();
    let mut current = Vec::new();
    for (&x, v) in xs.iter().zip(values) {
        match v {
            Some(y) => current.push((x, *y)),
            None if !current.is_empty() => out.push(std::mem::take(&mut current)),
            None => {}
        }
    }
    if !current.is_empty() {
        out.push(current);
    }
    out
}

/// The columns without a panel of their own design, in the order they first appear.
fn other_columns(logs: &[Log]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for log in logs {
        for c in &log.columns {
            if !KNOWN.contains(&c.name.as_str()) && !names.contains(&c.name) {
                names.push(c.name.clone());
            }
        }
    }
    names
}

/// A panel's title for a column without a panel of its own: its name, with what it means for
/// the finetune's diagnostics (`pg_finetune`'s log, stages/gan/src/pg.md).
fn column_title(name: &str) -> String {
    let meaning = match name {
        "quality_d_corr" => "correlation of D(G(z)) with the quality",
        "effective_batch" => "effective batch size, (sum w)^2 / sum w^2",
        "weight_mean" => "mean weight",
        "surrogate_corr" => "correlation of the surrogate's prediction with the quality",
        _ => return name.to_string(),
    };
    format!("{name}: {meaning}")
}
