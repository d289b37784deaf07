//! How fast a part's target agents move at the last observed frame: the backward difference
//! of their last two observed positions, the speed a constant-velocity prediction carries on.
//! `rankformer data stats` prints its quantiles per part and, beside the training part, the
//! share of each other part's targets faster than nearly all training targets: a model has
//! seen few walkers like those (a quarter of the eth site's 20-frame tracks are faster than
//! 2 m/s at the last observed step, a speed the other sites' tracks reach seven times in
//! 35 729; `docs/results-tried.md`, session 41).
//!
//! Reads observed frames only: no future position enters a figure.

use serde::Serialize;

use crate::window::Window;

/// The targets' speeds at the last observed frame, in length units per second, sorted.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LastSpeeds {
    sorted: Vec<f64>,
}

/// Quantiles of [`LastSpeeds`] (nearest rank), in length units per second.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SpeedSummary {
    /// Targets measured.
    pub targets: usize,
    /// The median speed.
    pub median: f64,
    /// The 90th percentile.
    pub p90: f64,
    /// The 99th percentile.
    pub p99: f64,
    /// The fastest target.
    pub max: f64,
}

impl LastSpeeds {
    /// The speeds of every target of `windows` at observed frame `obs − 1`, from its
    /// positions at frames `obs − 2` and `obs − 1` taken `dt` seconds apart. A target missing
    /// from either frame (none under the ETH/UCY protocols, where targets are seen in every
    /// frame) is left out; with fewer than two observed frames (`--obs 1`) no target has a
    /// last step, and the result is empty.
    ///
    /// # Panics
    /// If `dt` is not a positive finite number (a programmer error: every reader's
    /// configuration refuses such an interval).
    #[track_caller]
    pub fn of<'a>(windows: impl IntoIterator<Item = &'a Window>, obs: usize, dt: f64) -> Self {
        if obs < 2 {
            return Self::default();
        }
        assert!(
            dt.is_finite() && dt > 0.0,
            "LastSpeeds::of: frame interval {dt} s"
        );
        let mut sorted: Vec<f64> = windows
            .into_iter()
            .flat_map(|w| w.targets())
            .filter_map(|a| {
                let (p, q) = (
                    a.positions.get(obs - 2)?.as_ref()?,
                    a.positions.get(obs - 1)?.as_ref()?,
                );
                let speed = (q[0] - p[0]).hypot(q[1] - p[1]) / dt;
                speed.is_finite().then_some(speed)
            })
            .collect();
        sorted.sort_by(f64::total_cmp);
        Self { sorted }
    }

    /// Targets measured.
    pub fn len(&self) -> usize {
        self.sorted.len()
    }

    /// No target measured.
    pub fn is_empty(&self) -> bool {
        self.sorted.is_empty()
    }

    /// The nearest-rank `q`-quantile (`q` in `[0, 1]`): the smallest speed with at least a
    /// share `q` of the targets at or below it. `None` with no target.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        let n = self.sorted.len();
        if n == 0 {
            return None;
        }
        let rank = (q.clamp(0.0, 1.0) * n as f64).ceil() as usize;
        Some(self.sorted[rank.clamp(1, n) - 1])
    }

    /// The share of targets strictly faster than `speed` (0 with no target).
    pub fn share_above(&self, speed: f64) -> f64 {
        if self.sorted.is_empty() {
            return 0.0;
        }
        let at_or_below = self.sorted.partition_point(|&s| s <= speed);
        (self.sorted.len() - at_or_below) as f64 / self.sorted.len() as f64
    }

    /// Median, 90th and 99th percentiles and maximum; `None` with no target.
    pub fn summary(&self) -> Option<SpeedSummary> {
        Some(SpeedSummary {
            targets: self.len(),
            median: self.quantile(0.5)?,
            p90: self.quantile(0.9)?,
            p99: self.quantile(0.99)?,
            max: *self.sorted.last()?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::window::WindowAgent;

    /// A window of `obs + 2` frames whose targets walk straight at the given steps per frame.
    fn walkers(steps: &[f64], obs: usize) -> Window {
        let frames = obs + 2;
        Window {
            file: "toy".into(),
            frames: (0..frames as i64).map(|f| 10 * f).collect(),
            agents: steps
                .iter()
                .enumerate()
                .map(|(i, &s)| WindowAgent {
                    id: i as i64,
                    positions: (0..frames)
                        .map(|t| Some([s * t as f64, i as f64]))
                        .collect(),
                    target: true,
                })
                .collect(),
        }
    }

    #[test]
    fn speeds_are_the_last_observed_step_over_the_interval() {
        let s = LastSpeeds::of(&[walkers(&[0.4, 0.2, 0.0, 0.8], 8)], 8, 0.4);
        assert_eq!(s.len(), 4);
        let summary = s.summary().unwrap();
        assert!((summary.median - 0.5).abs() < 1e-12, "{summary:?}");
        assert!((summary.max - 2.0).abs() < 1e-12, "{summary:?}");
        assert!((s.quantile(0.0).unwrap() - 0.0).abs() < 1e-12);
        assert!((s.share_above(0.5) - 0.5).abs() < 1e-12);
        assert_eq!(s.share_above(2.5), 0.0);
    }

    #[test]
    fn only_observed_frames_count_and_context_agents_do_not() {
        let mut w = walkers(&[0.4, 0.4], 8);
        let before = LastSpeeds::of(std::slice::from_ref(&w), 8, 0.4);
        // A future frame's position and a context agent change nothing.
        w.agents[0].positions[9] = Some([1e6, -1e6]);
        w.agents.push(WindowAgent {
            id: 9,
            positions: (0..10).map(|t| Some([5.0 * t as f64, 0.0])).collect(),
            target: false,
        });
        assert_eq!(LastSpeeds::of(&[w], 8, 0.4), before);
    }

    #[test]
    fn a_target_missing_from_the_last_two_frames_is_left_out() {
        let mut w = walkers(&[0.4, 0.8], 8);
        w.agents[1].positions[6] = None;
        let s = LastSpeeds::of(&[w], 8, 0.4);
        assert_eq!(s.len(), 1);
        assert!((s.summary().unwrap().max - 1.0).abs() < 1e-12);
    }

    #[test]
    fn no_target_gives_no_summary() {
        let s = LastSpeeds::of(&[], 8, 0.4);
        assert!(s.is_empty() && s.summary().is_none() && s.quantile(0.5).is_none());
        assert_eq!(s.share_above(1.0), 0.0);
    }

    #[test]
    fn nearest_rank_quantiles() {
        // Whole steps over a one-second interval: the speeds 1, 2, ..., 100 exactly.
        let steps: Vec<f64> = (1..=100).map(f64::from).collect();
        let s = LastSpeeds::of(&[walkers(&steps, 8)], 8, 1.0);
        assert_eq!(s.quantile(0.5), Some(50.0));
        assert_eq!(s.quantile(0.99), Some(99.0));
        assert_eq!(s.quantile(1.0), Some(100.0));
        assert!((s.share_above(99.0) - 0.01).abs() < 1e-12);
    }

    #[test]
    fn one_observed_frame_has_no_last_step() {
        assert!(LastSpeeds::of(&[walkers(&[0.4], 1)], 1, 0.4).is_empty());
    }

    #[test]
    #[should_panic(expected = "LastSpeeds::of: frame interval 0 s")]
    fn a_zero_interval_is_a_programmer_error() {
        let _ = LastSpeeds::of(&[], 8, 0.0);
    }
}
