//! One scene on a chart: history black, ground-truth future grey, current positions as blue
//! dots, the predicted modes with opacity by probability, red arrows for impacts.

use std::ops::Range;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{ARROW_RGB, plot_err};

/// What one agent contributes to a scene figure.
#[derive(Clone, Debug, Default)]
pub struct AgentDrawing {
    /// Observed positions (in order; absent frames left out).
    pub history: Vec<[f64; 2]>,
    /// True future positions.
    pub future: Vec<[f64; 2]>,
    /// Position at the last observed frame, if present there.
    pub current: Option<[f64; 2]>,
    /// Predicted modes, each with its probability.
    pub modes: Vec<(Vec<[f64; 2]>, f64)>,
}

/// An arrow from `from` to `to`, `weight` in `[0, 1]` setting its width.
#[derive(Clone, Copy, Debug)]
pub struct Arrow {
    /// Tail (the influenced agent).
    pub from: [f64; 2],
    /// Head (the agent that influences it).
    pub to: [f64; 2],
    /// Normalised impact.
    pub weight: f64,
}

/// A scene to draw, in metres (or the dataset's units).
#[derive(Clone, Debug, Default)]
pub struct SceneDrawing {
    /// Caption above the chart.
    pub title: String,
    /// The agents.
    pub agents: Vec<AgentDrawing>,
    /// Impact arrows.
    pub arrows: Vec<Arrow>,
}

impl SceneDrawing {
    /// The extent of everything drawn: `(low corner, high corner)`, or `None` if nothing is.
    fn extent(&self) -> Option<([f64; 2], [f64; 2])> {
        let points = self.agents.iter().flat_map(|a| {
            a.history
                .iter()
                .chain(&a.future)
                .chain(a.current.iter())
                .chain(a.modes.iter().flat_map(|m| m.0.iter()))
        });
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in points.filter(|p| p[0].is_finite() && p[1].is_finite()) {
            for c in 0..2 {
                lo[c] = lo[c].min(p[c]);
                hi[c] = hi[c].max(p[c]);
            }
        }
        (lo[0] <= hi[0]).then_some((lo, hi))
    }

    /// Axis ranges for a plot of pixel aspect `aspect` (height / width): equal scale on both
    /// axes where the scene's shape allows; a scene much longer than wide (a highway) gets
    /// its short axis stretched by at most [`MAX_STRETCH`]. Returns the ranges and the
    /// stretch of y relative to x (1 = equal scale).
    fn ranges(&self, aspect: f64) -> (Range<f64>, Range<f64>, f64) {
        let Some((lo, hi)) = self.extent() else {
            return (-1.0..1.0, -1.0..1.0, 1.0);
        };
        let mid = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
        let mut half = [
            ((hi[0] - lo[0]) / 2.0).max(1.0) * 1.1,
            ((hi[1] - lo[1]) / 2.0).max(1.0) * 1.1,
        ];
        // Equal scale: y-half / x-half = aspect.
        let stretch;
        if half[1] < half[0] * aspect {
            let wanted = half[0] * aspect;
            stretch = (wanted / half[1]).clamp(1.0, MAX_STRETCH);
            half[1] = wanted / stretch;
        } else {
            let wanted = half[1] / aspect;
            let s = (wanted / half[0]).clamp(1.0, MAX_STRETCH);
            half[0] = wanted / s;
            stretch = 1.0 / s;
        }
        (
            mid[0] - half[0]..mid[0] + half[0],
            mid[1] - half[1]..mid[1] + half[1],
            stretch,
        )
    }

    /// The pixel height for a figure `width` wide that fits this scene at equal scale,
    /// within `[width / 3, width]`.
    pub fn fitting_height(&self, width: u32) -> u32 {
        let Some((lo, hi)) = self.extent() else {
            return width;
        };
        let ratio = ((hi[1] - lo[1]).max(2.0) / (hi[0] - lo[0]).max(2.0)).clamp(1.0 / 3.0, 1.0);
        (width as f64 * ratio).round() as u32
    }
}

/// The most a scene's short axis is stretched to stay readable.
pub const MAX_STRETCH: f64 = 8.0;

fn line(points: &[[f64; 2]]) -> Vec<(f64, f64)> {
    points.iter().map(|p| (p[0], p[1])).collect()
}

/// Draws `scene` on `area` (any plotters backend).
pub fn draw_scene<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    scene: &SceneDrawing,
) -> Result<(), String> {
    let (w, h) = area.dim_in_pixel();
    let (xr, yr, stretch) =
        scene.ranges((h.max(1) as f64 - 50.0).max(1.0) / (w.max(1) as f64 - 50.0).max(1.0));
    let span = xr.end - xr.start;
    let title = if (stretch - 1.0).abs() > 0.01 {
        format!("{} (y stretched ×{:.1})", scene.title, stretch)
    } else {
        scene.title.clone()
    };
    let mut chart = ChartBuilder::on(area)
        .caption(&title, ("sans-serif", 14))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(36)
        .build_cartesian_2d(xr, yr)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(215, 215, 215))
        .x_desc("x")
        .y_desc("y")
        .draw()
        .map_err(plot_err)?;
    let grey = RGBColor(150, 150, 150);
    let mode_colour = RGBColor(31, 119, 180);
    let arrow = RGBColor(ARROW_RGB.0, ARROW_RGB.1, ARROW_RGB.2);
    for a in &scene.agents {
        let top = a.modes.iter().map(|m| m.1).fold(0.0, f64::max).max(1e-12);
        for (points, prob) in &a.modes {
            let alpha = (0.15 + 0.85 * prob / top).clamp(0.15, 1.0);
            chart
                .draw_series(LineSeries::new(
                    line(points),
                    mode_colour.mix(alpha).stroke_width(2),
                ))
                .map_err(plot_err)?;
        }
        if !a.future.is_empty() {
            let mut f = a.current.into_iter().collect::<Vec<_>>();
            f.extend(&a.future);
            chart
                .draw_series(LineSeries::new(line(&f), grey.stroke_width(2)))
                .map_err(plot_err)?;
        }
        chart
            .draw_series(LineSeries::new(line(&a.history), BLACK.stroke_width(2)))
            .map_err(plot_err)?;
    }
    // Arrow geometry in pixels, so heads keep their shape on a stretched axis.
    let (pw, ph) = chart.plotting_area().dim_in_pixel();
    let sx = pw.max(1) as f64 / span;
    let sy = ph.max(1) as f64 / (yr_span(&chart));
    for ar in &scene.arrows {
        let (dx, dy) = ((ar.to[0] - ar.from[0]) * sx, (ar.to[1] - ar.from[1]) * sy);
        let len = (dx * dx + dy * dy).sqrt();
        if len < 1e-9 {
            continue;
        }
        let (ux, uy) = (dx / len, dy / len);
        let head = 14.0f64.min(0.4 * len);
        let gap = 5.0f64.min(0.2 * len);
        // Pixel offsets back to data units.
        let at = |along: f64, across: f64| {
            (
                ar.to[0] + (ux * along - uy * across) / sx,
                ar.to[1] + (uy * along + ux * across) / sy,
            )
        };
        let width = (1.0 + 5.0 * ar.weight).round() as u32;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(ar.from[0], ar.from[1]), at(-gap - head, 0.0)],
                arrow.mix(0.8).stroke_width(width),
            )))
            .map_err(plot_err)?;
        chart
            .draw_series(std::iter::once(Polygon::new(
                vec![
                    at(-gap, 0.0),
                    at(-gap - head, head * 0.45),
                    at(-gap - head, -head * 0.45),
                ],
                arrow.mix(0.8).filled(),
            )))
            .map_err(plot_err)?;
    }
    chart
        .draw_series(currents(scene).map(|p| Circle::new((p[0], p[1]), 4, BLUE.filled())))
        .map_err(plot_err)?;
    Ok(())
}

/// The y span of a chart's plotting area, in data units.
fn yr_span<DB: DrawingBackend>(
    chart: &ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
) -> f64 {
    let r = chart.y_range();
    (r.end - r.start).max(1e-12)
}

fn currents(scene: &SceneDrawing) -> impl Iterator<Item = [f64; 2]> + '_ {
    scene.agents.iter().filter_map(|a| a.current)
}

/// Renders scenes on a grid (`cols` wide) into one SVG string, each cell `cell` pixels
/// wide and `cell_height` high.
pub fn scenes_svg(
    scenes: &[SceneDrawing],
    cols: usize,
    cell: u32,
    cell_height: u32,
) -> Result<String, String> {
    let cols = cols.clamp(1, scenes.len().max(1));
    let rows = scenes.len().div_ceil(cols).max(1);
    let mut svg = String::new();
    {
        let root =
            SVGBackend::with_string(&mut svg, (cell * cols as u32, cell_height * rows as u32))
                .into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        for (area, scene) in root.split_evenly((rows, cols)).iter().zip(scenes) {
            draw_scene(area, scene)?;
        }
        root.present().map_err(plot_err)?;
    }
    Ok(svg)
}
