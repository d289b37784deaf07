//! Whether the top-1 choice follows a lateral manoeuvre (a lane change) or not: the targets
//! whose true future moves sideways by more than a threshold, against those whose top-1
//! mode does.

use serde::Serialize;

use crate::predict::WindowPrediction;

/// Counts of targets by whether their true future and their top-1 mode end more than the
/// threshold to the side (`|y|` at the last step, in the translated frame: the world's `y`
/// axis, across the road on the simulator).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct LateralAgreement {
    /// Targets whose true future ends beyond the threshold (a lane change).
    pub changes: usize,
    /// Of those, targets whose top-1 mode also does.
    pub changes_predicted: usize,
    /// Targets whose true future stays within the threshold (lane kept).
    pub keeps: usize,
    /// Of those, targets whose top-1 mode ends beyond the threshold anyway.
    pub keeps_predicted_as_change: usize,
}

impl LateralAgreement {
    /// Share of lane changes the top-1 choice predicts (0 when there is none).
    pub fn change_recall(&self) -> f64 {
        self.changes_predicted as f64 / self.changes.max(1) as f64
    }

    /// Share of kept lanes the top-1 choice turns into a change.
    pub fn false_change_rate(&self) -> f64 {
        self.keeps_predicted_as_change as f64 / self.keeps.max(1) as f64
    }
}

/// The counts over every target of `windows` (lateral offsets relative to each target's
/// last observed position).
pub fn lateral_agreement(windows: &[WindowPrediction], threshold: f64) -> LateralAgreement {
    let mut out = LateralAgreement::default();
    for w in windows {
        for ((agent, truth), &target) in w.agents.iter().zip(&w.truths).zip(&w.target) {
            let (Some(end), true) = (truth.last(), target) else {
                continue;
            };
            let top1 = agent
                .probs
                .iter()
                .enumerate()
                .fold(0, |b, (i, &v)| if v > agent.probs[b] { i } else { b });
            let predicted = agent.modes[top1]
                .last()
                .is_some_and(|p| p[1].abs() > threshold);
            if end[1].abs() > threshold {
                out.changes += 1;
                out.changes_predicted += usize::from(predicted);
            } else {
                out.keeps += 1;
                out.keeps_predicted_as_change += usize::from(predicted);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use trajdata::metrics::AgentPrediction;

    #[test]
    fn counts_follow_the_top1_mode_and_the_truth() {
        let agent = |probs: Vec<f64>| AgentPrediction {
            modes: vec![vec![[5.0, 0.1]], vec![[5.0, 3.0]]],
            probs,
        };
        let w = WindowPrediction {
            // Agent 0 changes lane and its top-1 (mode 1) does; agent 1 keeps its lane but
            // its top-1 (mode 1) changes; agent 2 changes and its top-1 (mode 0) keeps;
            // agent 3 is context, never counted.
            agents: vec![
                agent(vec![0.2, 0.8]),
                agent(vec![0.4, 0.6]),
                agent(vec![0.9, 0.1]),
                agent(vec![0.1, 0.9]),
            ],
            truths: vec![
                vec![[5.0, -3.4]],
                vec![[5.0, 0.5]],
                vec![[5.0, 2.0]],
                vec![[5.0, 3.0]],
            ],
            target: vec![true, true, true, false],
            ids: vec![0, 1, 2, 3],
            origins: vec![[0.0, 0.0]; 4],
        };
        let a = lateral_agreement(&[w], 1.75);
        assert_eq!(
            a,
            LateralAgreement {
                changes: 2,
                changes_predicted: 1,
                keeps: 1,
                keeps_predicted_as_change: 1,
            }
        );
        assert_eq!((a.change_recall(), a.false_change_rate()), (0.5, 1.0));
    }
}
