//! Drawing the histogram figure with plotters, once for PNG (bitmap backend, encoded by the
//! `png` crate with fixed settings) and once for SVG, from the same description.

use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;

use super::{HistogramParams, SeriesHistogram};
use crate::figure::{format_tick, format_value, series_color, Drawing};
use crate::series::{Bins, Series};

/// Fill opacity of the bars, so that overlapping series stay visible.
const FILL_ALPHA: f64 = 0.35;

struct Layer {
    label: String,
    mean_label: String,
    color: RGBColor,
    heights: Vec<f64>,
    mean: f64,
}

/// Everything the figure shows, independent of the backend.
pub(super) struct Figure {
    title: String,
    xlabel: String,
    ylabel: &'static str,
    width: u32,
    height: u32,
    bins: Bins,
    layers: Vec<Layer>,
}

impl Figure {
    pub fn new(
        params: &HistogramParams,
        bins: &Bins,
        series: &[Series],
        histograms: &[SeriesHistogram],
    ) -> Self {
        let layers = series
            .iter()
            .zip(histograms)
            .enumerate()
            .map(|(i, (s, h))| {
                let name = params.labels.get(&s.name).unwrap_or(&s.name);
                let mut label = format!("{name} (n = {}", s.values.len());
                if s.nan_count > 0 {
                    label.push_str(&format!(", {} NaN dropped", s.nan_count));
                }
                label.push(')');
                Layer {
                    label,
                    mean_label: format!("{name} mean = {}", format_value(h.mean)),
                    color: series_color(i),
                    heights: if params.density {
                        h.density.clone()
                    } else {
                        h.counts.iter().map(|&c| c as f64).collect()
                    },
                    mean: h.mean,
                }
            })
            .collect();
        Self {
            title: params.title.clone(),
            xlabel: params.xlabel.clone(),
            ylabel: if params.density { "density" } else { "count" },
            width: params.width,
            height: params.height,
            bins: *bins,
            layers,
        }
    }
}

impl Drawing for Figure {
    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn paint<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        // Sizes are for a 600-pixel-high figure and scale with the height.
        let scale = f64::from(self.height) / 600.0;
        let px = |v: f64| (v * scale).round().max(1.0);
        let font = |size: f64| ("sans-serif", px(size));

        let (lo, hi) = (self.bins.lo, self.bins.hi);
        let top = self.layers.iter().flat_map(|l| l.heights.iter().copied()).fold(0.0, f64::max);
        // Headroom above the tallest bar for the legend.
        let y_max = if top > 0.0 { top * 1.25 } else { 1.0 };

        let mut builder = ChartBuilder::on(root);
        builder
            .margin(px(16.0) as i32)
            .x_label_area_size(px(52.0) as i32)
            .y_label_area_size(px(76.0) as i32);
        if !self.title.is_empty() {
            let width = root.dim_in_pixel().0 as f64 - 2.0 * px(16.0);
            let size = crate::figure::fitted_size(root, &self.title, px(24.0), px(12.0), width);
            builder.caption(&self.title, ("sans-serif", size));
        }
        let mut chart = builder.build_cartesian_2d(lo..hi, 0.0..y_max)?;

        let x_ticks = |v: &f64| format_tick(*v, hi - lo);
        let y_ticks = |v: &f64| format_tick(*v, y_max);
        chart
            .configure_mesh()
            .disable_x_mesh()
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(215, 215, 215))
            .x_labels(8)
            .y_labels(6)
            .x_label_formatter(&x_ticks)
            .y_label_formatter(&y_ticks)
            .x_desc(self.xlabel.as_str())
            .y_desc(self.ylabel)
            .label_style(font(15.0))
            .axis_desc_style(font(17.0))
            .draw()?;

        let stroke = px(2.0) as u32;
        for layer in &self.layers {
            let color = layer.color;
            let bars = layer.heights.iter().enumerate().filter(|(_, h)| **h > 0.0).map(|(i, h)| {
                let (a, b) = (self.bins.edge(i), self.bins.edge(i + 1));
                Rectangle::new([(a, 0.0), (b, *h)], color.mix(FILL_ALPHA).filled())
            });
            let legend_box = px(7.0) as i32;
            chart.draw_series(bars)?.label(layer.label.as_str()).legend(move |(x, y)| {
                Rectangle::new(
                    [(x, y - legend_box), (x + 3 * legend_box, y + legend_box)],
                    color.mix(FILL_ALPHA * 1.6).filled(),
                )
            });
            chart.draw_series(LineSeries::new(
                self.outline(&layer.heights),
                color.stroke_width(stroke),
            ))?;
        }
        for layer in &self.layers {
            if !(lo..=hi).contains(&layer.mean) {
                continue;
            }
            let color = layer.color;
            let style = color.stroke_width(stroke + 1);
            let (dash, gap) = (px(9.0) as i32, px(5.0) as i32);
            chart
                .draw_series(DashedLineSeries::new(
                    [(layer.mean, 0.0), (layer.mean, y_max)],
                    dash,
                    gap,
                    style,
                ))?
                .label(layer.mean_label.as_str())
                .legend(move |(x, y)| {
                    DashedPathElement::new(
                        [(x, y), (x + 3 * dash / 2, y)],
                        dash / 2,
                        gap / 2,
                        style,
                    )
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .margin(px(10.0) as i32)
            .legend_area_size(px(34.0) as i32)
            .label_font(font(15.0))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .draw()?;
        Ok(())
    }
}

impl Figure {
    /// The outline of a step histogram: up and down the bar edges, from 0 to 0.
    fn outline(&self, heights: &[f64]) -> Vec<(f64, f64)> {
        let mut points = Vec::with_capacity(2 * heights.len() + 2);
        points.push((self.bins.lo, 0.0));
        for (i, &h) in heights.iter().enumerate() {
            points.push((self.bins.edge(i), h));
            points.push((self.bins.edge(i + 1), h));
        }
        points.push((self.bins.hi, 0.0));
        points
    }
}
