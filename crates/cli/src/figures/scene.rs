//! One scene on a chart: history black, ground-truth future grey, current positions as blue
//! dots, the predicted modes with opacity by probability, red arrows for impacts.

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
    /// Square bounds `(x range, y range)` around everything drawn, padded by 10%.
    fn bounds(&self) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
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
        if lo[0] > hi[0] {
            return (-1.0..1.0, -1.0..1.0);
        }
        let half = ((hi[0] - lo[0]).max(hi[1] - lo[1]) / 2.0).max(1.0) * 1.1;
        let mid = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
        (mid[0] - half..mid[0] + half, mid[1] - half..mid[1] + half)
    }
}

fn line(points: &[[f64; 2]]) -> Vec<(f64, f64)> {
    points.iter().map(|p| (p[0], p[1])).collect()
}

/// Draws `scene` on `area` (any plotters backend).
pub fn draw_scene<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    scene: &SceneDrawing,
) -> Result<(), String> {
    let (xr, yr) = scene.bounds();
    let span = xr.end - xr.start;
    let mut chart = ChartBuilder::on(area)
        .caption(&scene.title, ("sans-serif", 14))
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
    for ar in &scene.arrows {
        let (dx, dy) = (ar.to[0] - ar.from[0], ar.to[1] - ar.from[1]);
        let len = (dx * dx + dy * dy).sqrt();
        if len < 1e-9 {
            continue;
        }
        let (ux, uy) = (dx / len, dy / len);
        let head = (0.025 * span).min(0.4 * len);
        let tip = [ar.to[0] - ux * 0.01 * span, ar.to[1] - uy * 0.01 * span];
        let base = [tip[0] - ux * head, tip[1] - uy * head];
        let side = [-uy * head * 0.5, ux * head * 0.5];
        let width = (1.0 + 5.0 * ar.weight).round() as u32;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(ar.from[0], ar.from[1]), (base[0], base[1])],
                arrow.mix(0.8).stroke_width(width),
            )))
            .map_err(plot_err)?;
        chart
            .draw_series(std::iter::once(Polygon::new(
                vec![
                    (tip[0], tip[1]),
                    (base[0] + side[0], base[1] + side[1]),
                    (base[0] - side[0], base[1] - side[1]),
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

fn currents(scene: &SceneDrawing) -> impl Iterator<Item = [f64; 2]> + '_ {
    scene.agents.iter().filter_map(|a| a.current)
}

/// Renders scenes on a grid (`cols` wide) into one SVG string of `cell` pixels a scene.
pub fn scenes_svg(scenes: &[SceneDrawing], cols: usize, cell: u32) -> Result<String, String> {
    let cols = cols.clamp(1, scenes.len().max(1));
    let rows = scenes.len().div_ceil(cols).max(1);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (cell * cols as u32, cell * rows as u32))
            .into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        for (area, scene) in root.split_evenly((rows, cols)).iter().zip(scenes) {
            draw_scene(area, scene)?;
        }
        root.present().map_err(plot_err)?;
    }
    Ok(svg)
}
