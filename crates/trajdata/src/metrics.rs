//! Displacement metrics, the one implementation shared by baselines and models.
//!
//! Per target agent with `K` predicted modes: `ADE_k` is the mean over the predicted steps of
//! the L2 error of mode `k`, `FDE_k` the L2 error at the last step. Reported, averaged over
//! agents (not windows):
//! - top-1: the errors of the mode with the highest probability (first on ties);
//! - min over K, per agent (Social-STGCNN, AgentFormer): `min_k ADE_k`, `min_k FDE_k`,
//!   each minimised on its own;
//! - min over K, joint (Social-GAN): one mode index per window, the one minimising the sum
//!   over the window's agents (separately for ADE and FDE).
//!
//! And two measures of the ranker, whatever its argmax: the mean `−ln π` of each target's
//! min-ADE mode (`ln K` for a uniform ranker), and how often the most probable mode is one
//! and the same mode index (1 for a ranker that has collapsed to a constant choice).

use serde::{Deserialize, Serialize};

/// Predictions for one target agent: `modes[k][t]` positions and `probs[k]`.
#[derive(Clone, Debug)]
pub struct AgentPrediction {
    /// `K` trajectories of `T_pred` positions.
    pub modes: Vec<Vec<[f64; 2]>>,
    /// Mode probabilities (any positive scores; only their order matters).
    pub probs: Vec<f64>,
}

/// Running sums of the metrics over windows.
#[derive(Clone, Debug, Default)]
pub struct MetricsAccumulator {
    windows: usize,
    targets: usize,
    k: usize,
    top1_ade: f64,
    top1_fde: f64,
    min_ade: f64,
    min_fde: f64,
    joint_ade: f64,
    joint_fde: f64,
    top1_hits: usize,
    /// Σ −ln π(min-ADE mode), π normalised per agent.
    ranker_nll: f64,
    /// Per mode index: targets whose most probable mode it is.
    picks: Vec<usize>,
    /// Per mode index: targets whose min-ADE mode it is.
    wins: Vec<usize>,
}

/// Final metrics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Windows evaluated.
    pub windows: usize,
    /// Target agents evaluated.
    pub targets: usize,
    /// Modes per agent.
    pub k: usize,
    /// Top-1 ADE.
    pub top1_ade: f64,
    /// Top-1 FDE.
    pub top1_fde: f64,
    /// Per-agent min-over-K ADE.
    pub min_ade: f64,
    /// Per-agent min-over-K FDE.
    pub min_fde: f64,
    /// Joint (per-window) min-over-K ADE.
    pub joint_min_ade: f64,
    /// Joint (per-window) min-over-K FDE.
    pub joint_min_fde: f64,
    /// Fraction of targets whose most probable mode is also their min-ADE mode (how well the
    /// ranker selects; 1/K for a uniform guess).
    pub top1_hit_rate: f64,
    /// Mean `−ln π` of each target's min-ADE mode (π normalised): what the ranker knows
    /// about which mode comes closest, argmax or not (`ln K` for a uniform ranker, 0 for
    /// K = 1).
    #[serde(default)]
    pub ranker_nll: f64,
    /// Share of targets whose most probable mode is the mode index chosen most often:
    /// 1 when the ranker always picks the same index (a constant choice, so top-1 is one
    /// fixed mode's error), as low as 1/K when its choices spread over all modes.
    #[serde(default)]
    pub top1_mode_share: f64,
    /// Share of targets whose min-ADE mode is the mode index that is most often the
    /// min-ADE one: the hit rate of the best constant choice, what `top1_hit_rate` must
    /// beat for the ranker to know more than which mode is best on average.
    #[serde(default)]
    pub best_fixed_hit_rate: f64,
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// `(ADE, FDE)` of one trajectory against the truth.
///
/// # Panics
/// If the lengths differ or are zero.
#[track_caller]
pub fn ade_fde(pred: &[[f64; 2]], truth: &[[f64; 2]]) -> (f64, f64) {
    assert!(
        !truth.is_empty() && pred.len() == truth.len(),
        "ade_fde: {} predicted steps for {} true ones",
        pred.len(),
        truth.len()
    );
    let ade = pred
        .iter()
        .zip(truth)
        .map(|(&p, &t)| dist(p, t))
        .sum::<f64>()
        / truth.len() as f64;
    (ade, dist(pred[pred.len() - 1], truth[truth.len() - 1]))
}

impl MetricsAccumulator {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one window: `preds[i]` and `truths[i]` for each of its target agents.
    ///
    /// # Panics
    /// If the lists disagree in length or an agent's mode count differs from the window's
    /// first agent's.
    #[track_caller]
    pub fn add_window(&mut self, preds: &[AgentPrediction], truths: &[Vec<[f64; 2]>]) {
        assert_eq!(
            preds.len(),
            truths.len(),
            "add_window: {} predictions for {} targets",
            preds.len(),
            truths.len()
        );
        if preds.is_empty() {
            return;
        }
        let k = preds[0].modes.len();
        assert!(k > 0, "add_window: an agent has no predicted mode");
        if self.k == 0 {
            self.k = k;
        }
        if self.picks.len() < k {
            self.picks.resize(k, 0);
            self.wins.resize(k, 0);
        }
        let mut joint_ade = vec![0.0; k];
        let mut joint_fde = vec![0.0; k];
        for (p, truth) in preds.iter().zip(truths) {
            assert!(
                p.modes.len() == k && p.probs.len() == k,
                "add_window: agents disagree on the number of modes"
            );
            let errors: Vec<(f64, f64)> = p.modes.iter().map(|m| ade_fde(m, truth)).collect();
            let best = p
                .probs
                .iter()
                .enumerate()
                .fold(0, |b, (i, &v)| if v > p.probs[b] { i } else { b });
            self.top1_ade += errors[best].0;
            self.top1_fde += errors[best].1;
            // The min-ADE mode (first on ties).
            let winner = errors
                .iter()
                .enumerate()
                .fold(0, |w, (i, e)| if e.0 < errors[w].0 { i } else { w });
            let best_ade = errors[winner].0;
            if errors[best].0 <= best_ade {
                self.top1_hits += 1;
            }
            self.picks[best] += 1;
            self.wins[winner] += 1;
            let total: f64 = p.probs.iter().sum();
            self.ranker_nll -= (p.probs[winner] / total).ln();
            self.min_ade += best_ade;
            self.min_fde += errors.iter().map(|e| e.1).fold(f64::INFINITY, f64::min);
            for (j, e) in errors.iter().enumerate() {
                joint_ade[j] += e.0;
                joint_fde[j] += e.1;
            }
        }
        self.joint_ade += joint_ade.iter().copied().fold(f64::INFINITY, f64::min);
        self.joint_fde += joint_fde.iter().copied().fold(f64::INFINITY, f64::min);
        self.targets += preds.len();
        self.windows += 1;
    }

    /// The running sums as numbers (`windows, targets, k, top-1 ADE, top-1 FDE, min ADE, min
    /// FDE, joint ADE, joint FDE, top-1 hits, ranker NLL`, then the `k` per-mode pick counts,
    /// then the `k` per-mode win counts):
    /// what ranks add up when a validation is sharded. [`from_sums`](Self::from_sums) takes
    /// them back.
    pub fn sums(&self, k: usize) -> Vec<f64> {
        let mut out = vec![
            self.windows as f64,
            self.targets as f64,
            self.k as f64,
            self.top1_ade,
            self.top1_fde,
            self.min_ade,
            self.min_fde,
            self.joint_ade,
            self.joint_fde,
            self.top1_hits as f64,
            self.ranker_nll,
        ];
        out.extend((0..k).map(|i| self.picks.get(i).copied().unwrap_or(0) as f64));
        out.extend((0..k).map(|i| self.wins.get(i).copied().unwrap_or(0) as f64));
        out
    }

    /// An accumulator from [`sums`](Self::sums) (made with the same `k`) added over shards;
    /// `k` is the largest of the shards' (a shard with no window has none), passed separately
    /// since sums add it up.
    ///
    /// # Panics
    /// If `sums` does not hold the 11 sums and `k` pick and `k` win counts.
    #[track_caller]
    pub fn from_sums(sums: &[f64], k: usize) -> Self {
        assert_eq!(
            sums.len(),
            11 + 2 * k,
            "from_sums: {} sums for k = {k} (expected 11 + 2k)",
            sums.len()
        );
        Self {
            windows: sums[0].round() as usize,
            targets: sums[1].round() as usize,
            k,
            top1_ade: sums[3],
            top1_fde: sums[4],
            min_ade: sums[5],
            min_fde: sums[6],
            joint_ade: sums[7],
            joint_fde: sums[8],
            top1_hits: sums[9].round() as usize,
            ranker_nll: sums[10],
            picks: sums[11..11 + k]
                .iter()
                .map(|v| v.round() as usize)
                .collect(),
            wins: sums[11 + k..].iter().map(|v| v.round() as usize).collect(),
        }
    }

    /// The averages so far (zeros when nothing was added).
    pub fn finish(&self) -> Metrics {
        let n = self.targets.max(1) as f64;
        Metrics {
            windows: self.windows,
            targets: self.targets,
            k: self.k,
            top1_ade: self.top1_ade / n,
            top1_fde: self.top1_fde / n,
            min_ade: self.min_ade / n,
            min_fde: self.min_fde / n,
            joint_min_ade: self.joint_ade / n,
            joint_min_fde: self.joint_fde / n,
            top1_hit_rate: self.top1_hits as f64 / n,
            ranker_nll: self.ranker_nll / n,
            top1_mode_share: self.picks.iter().copied().max().unwrap_or(0) as f64 / n,
            best_fixed_hit_rate: self.wins.iter().copied().max().unwrap_or(0) as f64 / n,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn top1_min_and_joint_differ_as_defined() {
        let truth = vec![vec![[1.0, 0.0], [2.0, 0.0]], vec![[0.0, 1.0], [0.0, 2.0]]];
        // Agent 0: mode 0 exact, mode 1 off by 1; agent 1: mode 0 off by 2, mode 1 exact.
        let a0 = AgentPrediction {
            modes: vec![truth[0].clone(), vec![[1.0, 1.0], [2.0, 1.0]]],
            probs: vec![0.2, 0.8],
        };
        let a1 = AgentPrediction {
            modes: vec![vec![[0.0, 3.0], [0.0, 4.0]], truth[1].clone()],
            probs: vec![0.9, 0.1],
        };
        let mut acc = MetricsAccumulator::new();
        acc.add_window(&[a0, a1], &truth);
        let m = acc.finish();
        assert_eq!((m.windows, m.targets, m.k), (1, 2, 2));
        assert!((m.top1_ade - 1.5).abs() < 1e-12); // agent 0 picks mode 1 (1.0), agent 1 mode 0 (2.0)
        assert!((m.min_ade - 0.0).abs() < 1e-12);
        assert!((m.joint_min_ade - 0.5).abs() < 1e-12); // mode 1: 1 + 0 = 1 over 2 agents
        assert!((m.top1_fde - 1.5).abs() < 1e-12);
        // Winners: agent 0 mode 0 (π 0.2), agent 1 mode 1 (π 0.1).
        assert!((m.ranker_nll - (-(0.2f64.ln()) - 0.1f64.ln()) / 2.0).abs() < 1e-12);
        // Picks: mode 1 once, mode 0 once.
        assert!((m.top1_mode_share - 0.5).abs() < 1e-12);
        // Winners: mode 0 once, mode 1 once: the best constant choice hits one of two.
        assert!((m.best_fixed_hit_rate - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_constant_ranker_has_mode_share_one_and_unnormalised_scores_are_normalised() {
        let truth = vec![vec![[1.0, 0.0]], vec![[0.0, 1.0]]];
        let agent = |t: &Vec<[f64; 2]>| AgentPrediction {
            modes: vec![vec![[5.0, 5.0]], t.clone(), vec![[9.0, 9.0]]],
            probs: vec![1.0, 2.0, 5.0],
        };
        let mut acc = MetricsAccumulator::new();
        acc.add_window(&[agent(&truth[0]), agent(&truth[1])], &truth);
        let m = acc.finish();
        assert_eq!(m.top1_mode_share, 1.0);
        assert_eq!(m.top1_hit_rate, 0.0);
        // Mode 1 is every target's best: a constant choice of it would hit all of them.
        assert_eq!(m.best_fixed_hit_rate, 1.0);
        assert!((m.ranker_nll - (8.0f64 / 2.0).ln()).abs() < 1e-12);
    }

    #[test]
    fn sums_of_two_shards_give_the_metrics_of_the_whole() {
        let truth = vec![vec![[1.0, 0.0], [2.0, 0.0]]];
        let window = |probs: Vec<f64>| {
            vec![AgentPrediction {
                modes: vec![truth[0].clone(), vec![[1.0, 1.0], [2.0, 2.0]]],
                probs,
            }]
        };
        let (mut whole, mut a, mut b) = (
            MetricsAccumulator::new(),
            MetricsAccumulator::new(),
            MetricsAccumulator::new(),
        );
        for (shard, probs) in [(&mut a, vec![0.3, 0.7]), (&mut b, vec![0.6, 0.4])] {
            shard.add_window(&window(probs.clone()), &truth);
            whole.add_window(&window(probs), &truth);
        }
        let added: Vec<f64> = a
            .sums(2)
            .iter()
            .zip(b.sums(2))
            .map(|(x, y)| x + y)
            .collect();
        assert_eq!(
            MetricsAccumulator::from_sums(&added, 2).finish(),
            whole.finish()
        );
        assert_eq!(whole.finish().top1_mode_share, 0.5);
    }
}
