//! Constant-velocity and least-squares linear baselines, scored by [`crate::metrics`].

use serde::Serialize;

use crate::metrics::{AgentPrediction, Metrics, MetricsAccumulator};
use crate::window::Window;

/// A baseline predictor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Baseline {
    /// The last observed displacement, repeated.
    Cv,
    /// A least-squares line through the observed positions, extended at its fitted velocity.
    Linear,
}

impl Baseline {
    /// The name used in reports.
    pub fn name(self) -> &'static str {
        match self {
            Baseline::Cv => "cv",
            Baseline::Linear => "linear",
        }
    }

    /// Predicts `pred` positions from `observed` ones (at least two).
    ///
    /// # Panics
    /// If fewer than two positions are observed.
    #[track_caller]
    pub fn predict(self, observed: &[[f64; 2]], pred: usize) -> Vec<[f64; 2]> {
        let n = observed.len();
        assert!(
            n >= 2,
            "baseline: needs at least 2 observed positions, got {n}"
        );
        match self {
            Baseline::Cv => {
                let last = observed[n - 1];
                let v = [last[0] - observed[n - 2][0], last[1] - observed[n - 2][1]];
                (1..=pred)
                    .map(|s| [last[0] + s as f64 * v[0], last[1] + s as f64 * v[1]])
                    .collect()
            }
            Baseline::Linear => {
                // Fit p(t) = a + b·t over t = 0..n-1 per coordinate.
                let tm = (n as f64 - 1.0) / 2.0;
                let stt: f64 = (0..n).map(|t| (t as f64 - tm).powi(2)).sum();
                let fit = |c: usize| {
                    let mean = observed.iter().map(|p| p[c]).sum::<f64>() / n as f64;
                    let b = (0..n)
                        .map(|t| (t as f64 - tm) * (observed[t][c] - mean))
                        .sum::<f64>()
                        / stt;
                    (mean - b * tm, b)
                };
                let ((ax, bx), (ay, by)) = (fit(0), fit(1));
                (0..pred)
                    .map(|s| {
                        let t = (n + s) as f64;
                        [ax + bx * t, ay + by * t]
                    })
                    .collect()
            }
        }
    }
}

/// Scores a baseline on every target agent of `windows` (`obs` observed frames each).
pub fn evaluate(baseline: Baseline, windows: &[Window], obs: usize) -> Metrics {
    let mut acc = MetricsAccumulator::new();
    for w in windows {
        let mut preds = Vec::new();
        let mut truths = Vec::new();
        for a in w.targets() {
            let track: Vec<[f64; 2]> = a
                .positions
                .iter()
                .map(|p| p.expect("targets are present in every frame"))
                .collect();
            let (seen, future) = track.split_at(obs);
            preds.push(AgentPrediction {
                modes: vec![baseline.predict(seen, future.len())],
                probs: vec![1.0],
            });
            truths.push(future.to_vec());
        }
        acc.add_window(&preds, &truths);
    }
    acc.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_baselines_extend_a_straight_line_exactly() {
        let obs: Vec<[f64; 2]> = (0..8)
            .map(|t| [0.5 * t as f64, 1.0 - 0.25 * t as f64])
            .collect();
        for b in [Baseline::Cv, Baseline::Linear] {
            let p = b.predict(&obs, 3);
            for (s, q) in p.iter().enumerate() {
                let t = (8 + s) as f64;
                assert!(
                    (q[0] - 0.5 * t).abs() < 1e-12 && (q[1] - (1.0 - 0.25 * t)).abs() < 1e-12,
                    "{b:?}"
                );
            }
        }
    }

    #[test]
    fn cv_uses_only_the_last_displacement() {
        let obs = [[0.0, 0.0], [5.0, 5.0], [6.0, 5.0]];
        assert_eq!(Baseline::Cv.predict(&obs, 2), vec![[7.0, 5.0], [8.0, 5.0]]);
    }
}
