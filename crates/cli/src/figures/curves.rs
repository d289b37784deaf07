//! Training curves from a run's `metrics.csv`: the losses and the validation ADE/FDE per
//! epoch, side by side.

use std::path::Path;

use plotters::prelude::*;

use super::plot_err;

/// One epoch's row of `metrics.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpochRow {
    /// Epoch (0-based).
    pub epoch: f64,
    /// Named values of the row (`loss`, `traj_loss`, `val_top1_ade`, ...).
    pub values: Vec<(String, f64)>,
}

impl EpochRow {
    fn get(&self, name: &str) -> Option<f64> {
        self.values.iter().find(|v| v.0 == name).map(|v| v.1)
    }
}

/// Reads `metrics.csv`.
///
/// # Errors
/// Unreadable file, no header, a missing `epoch` column or a field that is not a number,
/// with the file and line named.
pub fn read_metrics(path: &Path) -> Result<Vec<EpochRow>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or_else(|| format!("{}: empty file", path.display()))?
        .split(',')
        .collect();
    let epoch_col = header
        .iter()
        .position(|&h| h == "epoch")
        .ok_or_else(|| format!("{}: no `epoch` column", path.display()))?;
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, line)| {
            let fields: Vec<&str> = line.split(',').collect();
            if fields.len() != header.len() {
                return Err(format!(
                    "{}:{}: {} fields, the header has {}",
                    path.display(),
                    i + 2,
                    fields.len(),
                    header.len()
                ));
            }
            let values = header
                .iter()
                .zip(&fields)
                .map(|(h, f)| {
                    f.trim()
                        .parse::<f64>()
                        .map(|v| (h.to_string(), v))
                        .map_err(|_| {
                            format!("{}:{}: {h} = `{f}` is not a number", path.display(), i + 2)
                        })
                })
                .collect::<Result<Vec<_>, _>>()?;
            Ok(EpochRow {
                epoch: values[epoch_col].1,
                values,
            })
        })
        .collect()
}

/// The two panels as one SVG: losses (total, `L_traj`, `L_prob`) and validation top-1 and
/// min ADE/FDE, per epoch.
pub fn curves_svg(rows: &[EpochRow], title: &str) -> Result<String, String> {
    if rows.is_empty() {
        return Err("metrics.csv has no epoch yet: nothing to plot".into());
    }
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1100, 420)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let root = root.titled(title, ("sans-serif", 16)).map_err(plot_err)?;
        let panels = root.split_evenly((1, 2));
        let palette = [
            RGBColor(31, 119, 180),
            RGBColor(255, 127, 14),
            RGBColor(44, 160, 44),
            RGBColor(148, 103, 189),
        ];
        let sets: [(&str, &[(&str, &str)]); 2] = [
            (
                "training loss",
                &[
                    ("loss", "L"),
                    ("traj_loss", "L_traj"),
                    ("prob_loss", "L_prob"),
                ],
            ),
            (
                "validation (m)",
                &[
                    ("val_top1_ade", "top-1 ADE"),
                    ("val_top1_fde", "top-1 FDE"),
                    ("val_min_ade", "min ADE"),
                    ("val_min_fde", "min FDE"),
                ],
            ),
        ];
        for (area, (label, series)) in panels.iter().zip(sets) {
            let data: Vec<(&str, Vec<(f64, f64)>)> = series
                .iter()
                .map(|(col, name)| {
                    let pts = rows
                        .iter()
                        .filter_map(|r| r.get(col).map(|v| (r.epoch, v)))
                        .filter(|p| p.1.is_finite())
                        .collect();
                    (*name, pts)
                })
                .collect();
            let ys = data.iter().flat_map(|d| d.1.iter().map(|p| p.1));
            let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
                (a.min(y), b.max(y))
            });
            let (lo, hi) = if lo <= hi { (lo, hi) } else { (0.0, 1.0) };
            let pad = ((hi - lo) * 0.08).max(1e-3);
            let x_hi = rows.last().map_or(1.0, |r| r.epoch).max(1.0);
            let mut chart = ChartBuilder::on(area)
                .caption(label, ("sans-serif", 14))
                .margin(10)
                .x_label_area_size(30)
                .y_label_area_size(50)
                .build_cartesian_2d(0.0..x_hi, (lo - pad).min(0.0).max(lo - pad)..hi + pad)
                .map_err(plot_err)?;
            chart
                .configure_mesh()
                .x_desc("epoch")
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(plot_err)?;
            for ((name, pts), colour) in data.into_iter().zip(palette) {
                chart
                    .draw_series(LineSeries::new(pts, colour.stroke_width(2)))
                    .map_err(plot_err)?
                    .label(name)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2))
                    });
            }
            chart
                .configure_series_labels()
                .border_style(BLACK)
                .background_style(WHITE.mix(0.9))
                .draw()
                .map_err(plot_err)?;
        }
        root.present().map_err(plot_err)?;
    }
    Ok(svg)
}
