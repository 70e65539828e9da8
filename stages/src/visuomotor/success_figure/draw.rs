//! The success figure: which panels, groups and bars the tables give ([`Figure::new`]) and
//! drawing them with plotters, once for PNG and once for SVG, from the same description.

use std::collections::BTreeSet;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{Counts, SuccessFigureParams};
use crate::figure::{fitted_size, series_color, Drawing};

/// The top of the rate axis, above 1 to leave room for the counts over a full bar.
pub const Y_TOP: f64 = 1.16;
/// The share of a group's width its bars take, and the share of a bar's slot left as a gap.
const GROUP_FILL: f64 = 0.8;
const BAR_GAP: f64 = 0.12;
const COUNT_COLOR: RGBColor = RGBColor(50, 50, 50);
const SEPARATOR: RGBColor = RGBColor(170, 170, 170);

/// A group of bars: its label and, per table, (successes, episodes) where it has episodes.
struct Group {
    label: String,
    bars: Vec<Option<(u32, u32)>>,
}

struct Panel {
    title: String,
    groups: Vec<Group>,
}

/// Everything the figure shows, independent of the backend.
pub struct Figure {
    title: String,
    width: u32,
    panel_height: u32,
    legend: Vec<(String, RGBColor)>,
    panels: Vec<Panel>,
}

impl Figure {
    /// The figure of `tables` (label, counts), in drawing order.
    pub fn new(tables: &[(String, Counts)], params: &SuccessFigureParams) -> Figure {
        let keys: BTreeSet<_> = tables.iter().flat_map(|(_, c)| c.keys()).collect();
        let cells: BTreeSet<_> = keys.iter().map(|k| (&k.0, &k.1)).collect();
        let panels = cells
            .into_iter()
            .map(|(task, condition)| {
                let objects: BTreeSet<_> = keys
                    .iter()
                    .filter(|k| (&k.0, &k.1) == (task, condition))
                    .map(|k| &k.2)
                    .collect();
                let mut groups: Vec<Group> = objects
                    .iter()
                    .map(|object| Group {
                        label: object.1.clone(),
                        bars: tables
                            .iter()
                            .map(|(_, c)| {
                                c.get(&(task.clone(), condition.clone(), (*object).clone()))
                                    .copied()
                                    .filter(|&(_, e)| e > 0)
                            })
                            .collect(),
                    })
                    .collect();
                let mean = (0..tables.len())
                    .map(|i| {
                        let (s, e) = groups
                            .iter()
                            .filter_map(|g| g.bars[i])
                            .fold((0, 0), |(s, e), (gs, ge)| (s + gs, e + ge));
                        (e > 0).then_some((s, e))
                    })
                    .collect();
                groups.push(Group { label: "mean".to_string(), bars: mean });
                let title = format!("{}, {}: success rate per object", task.1, condition.1);
                Panel { title, groups }
            })
            .collect();
        let legend = tables
            .iter()
            .enumerate()
            .map(|(i, (label, _))| (label.clone(), series_color(i)))
            .collect();
        Figure {
            title: params.title.clone(),
            width: params.width,
            panel_height: params.panel_height,
            legend,
            panels,
        }
    }

    /// The number of panels.
    pub fn panels(&self) -> usize {
        self.panels.len()
    }

    /// The height of the title and the legend above the panels.
    pub fn header_height(&self) -> u32 {
        let title = if self.title.is_empty() { 0 } else { 34 };
        8 + title + 28
    }

    /// The title and a row of legend entries, shrunk to fit the width when they are many.
    fn draw_header<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let mut y = 8;
        if !self.title.is_empty() {
            let size = fitted_size(area, &self.title, 20.0, 9.0, f64::from(self.width - 16));
            let style = TextStyle::from(("sans-serif", size).into_font())
                .pos(Pos::new(HPos::Center, VPos::Top));
            area.draw(&Text::new(self.title.as_str(), (self.width as i32 / 2, y), style))?;
            y += 34;
        }
        let (left, swatch, pad) = (72, 14, 24);
        let labels: String =
            self.legend.iter().map(|(l, _)| l.as_str()).collect::<Vec<_>>().join("");
        let room = self.width as i32 - left - 16 - self.legend.len() as i32 * (swatch + 6 + pad);
        let size = fitted_size(area, &labels, 14.0, 8.0, f64::from(room.max(1)));
        let font = TextStyle::from(("sans-serif", size).into_font())
            .pos(Pos::new(HPos::Left, VPos::Center));
        let mut x = left;
        let mid = y + 10;
        for (label, color) in &self.legend {
            area.draw(&Rectangle::new(
                [(x, mid - swatch / 2), (x + swatch, mid + swatch / 2)],
                color.filled(),
            ))?;
            area.draw(&Text::new(label.as_str(), (x + swatch + 6, mid), font.clone()))?;
            let w = area.estimate_text_size(label, &font).map_or(0, |(w, _)| w as i32);
            x += swatch + 6 + w + pad;
        }
        Ok(())
    }

    fn draw_panel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        panel: &Panel,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let groups = panel.groups.len();
        let bars = self.legend.len().max(1);
        let mut chart = ChartBuilder::on(area)
            .margin_left(12)
            .margin_right(24)
            .margin_top(4)
            .margin_bottom(4)
            .caption(&panel.title, ("sans-serif", 16.0))
            .x_label_area_size(28)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..groups as f64, 0f64..Y_TOP)?;
        // Rate ticks up to 100% only; the room above is for the counts.
        let y_label =
            |v: &f64| if *v > 1.0 + 1e-9 { String::new() } else { format!("{:.0}%", v * 100.0) };
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_labels(7)
            .bold_line_style(RGBColor(225, 225, 225))
            .light_line_style(WHITE)
            .y_label_formatter(&y_label)
            .label_style(("sans-serif", 13.0))
            .draw()?;
        // The group labels under the axis, at the groups' centers.
        let (base_x, base_y) = area.get_base_pixel();
        let label_style = TextStyle::from(("sans-serif", 13.0).into_font())
            .pos(Pos::new(HPos::Center, VPos::Top));
        for (g, group) in panel.groups.iter().enumerate() {
            let (x, y) = chart.backend_coord(&(g as f64 + 0.5, 0.0));
            let at = (x - base_x, y - base_y + 6);
            area.draw(&Text::new(group.label.as_str(), at, label_style.clone()))?;
        }
        // The mean apart from the objects.
        let split = (groups - 1) as f64;
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(split, 0.0), (split, Y_TOP)],
            SEPARATOR.stroke_width(1),
        )))?;
        let slot = GROUP_FILL / bars as f64;
        let (plot_w, _) = chart.plotting_area().dim_in_pixel();
        let slot_px = f64::from(plot_w) / groups as f64 * slot;
        let widest = panel
            .groups
            .iter()
            .flat_map(|g| g.bars.iter().flatten())
            .map(|(s, e)| format!("{s}/{e}"))
            .max_by_key(String::len)
            .unwrap_or_default();
        let size = fitted_size(area, &widest, 12.0, 7.0, slot_px * 1.1);
        let count_style = TextStyle::from(("sans-serif", size).into_font())
            .color(&COUNT_COLOR)
            .pos(Pos::new(HPos::Center, VPos::Bottom));
        for (g, group) in panel.groups.iter().enumerate() {
            for (i, bar) in group.bars.iter().enumerate() {
                let x0 = g as f64 + (1.0 - GROUP_FILL) / 2.0 + i as f64 * slot;
                let (a, b) = (x0 + slot * BAR_GAP / 2.0, x0 + slot * (1.0 - BAR_GAP / 2.0));
                let center = (a + b) / 2.0;
                let Some((s, e)) = *bar else {
                    chart.draw_series(std::iter::once(
                        EmptyElement::at((center, 0.0))
                            + Text::new("–".to_string(), (0, -2), count_style.clone()),
                    ))?;
                    continue;
                };
                let rate = f64::from(s) / f64::from(e);
                if s > 0 {
                    chart.draw_series(std::iter::once(Rectangle::new(
                        [(a, 0.0), (b, rate)],
                        series_color(i).filled(),
                    )))?;
                }
                chart.draw_series(std::iter::once(
                    EmptyElement::at((center, rate))
                        + Text::new(format!("{s}/{e}"), (0, -2), count_style.clone()),
                ))?;
            }
        }
        Ok(())
    }
}

impl Drawing for Figure {
    fn size(&self) -> (u32, u32) {
        let panels = self.panels.len().max(1) as u32;
        (self.width, self.header_height() + self.panel_height * panels)
    }

    fn paint<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let (header, body) = root.split_vertically(self.header_height());
        self.draw_header(&header)?;
        let areas = body.split_evenly((self.panels.len().max(1), 1));
        for (area, panel) in areas.iter().zip(&self.panels) {
            self.draw_panel(area, panel)?;
        }
        Ok(())
    }
}
