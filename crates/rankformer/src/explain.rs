//! The paper's interpretation of spatial attention: the impact of agent `j` on agent `i`,
//! `I_ij = Σ_h ||α^h_ij · v^h_j|| = Σ_h α^h_ij ||v^h_j||` (summed over heads, as the paper
//! does), normalised per agent `i` and frame over the other agents `j ≠ i` (self-impact
//! removed), links under a threshold dropped.

use autograd::{Float, Tape};
use nn::{Mode, ParamStore};
use trajdata::batch::batch;
use trajdata::scene::{SceneConfig, scene};
use trajdata::window::Window;

use crate::input::{Decode, ModelInput};
use crate::model::{RankFormer, SpatialLayer, SpatialTrace};
use crate::predict::{WindowPrediction, unpack};

/// One link: how much agent `j` drives agent `i` at an observed frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Impact {
    /// Scene of the batch.
    pub scene: usize,
    /// Observed frame (0-based within the window).
    pub frame: usize,
    /// The influenced agent (slot in its scene).
    pub i: usize,
    /// The influencing agent (slot in its scene).
    pub j: usize,
    /// `I_ij / Σ_{j'≠i} I_ij'`, in `[0, 1]`.
    pub impact: f64,
}

/// The normalised impacts of one traced spatial layer for every present agent pair of every
/// scene and observed frame, keeping links with `impact ≥ threshold`.
///
/// # Panics
/// If the trace does not fit the input's `[S·T, H, N, N]` grid.
#[track_caller]
pub fn impacts<T: Float>(
    trace: &SpatialTrace<T>,
    input: &ModelInput<T>,
    threshold: f64,
) -> Vec<Impact> {
    impacts_on_grid(trace, &input.obs_mask, input.scenes, threshold)
}

/// [`impacts`] from the presence mask alone: `present` is `[S, N, T]` (scene, agent slot,
/// observed frame), the trace's grid `[S·T, H, N, N]`.
///
/// # Panics
/// If the trace and the mask do not fit each other.
#[track_caller]
pub fn impacts_on_grid<T: Float>(
    trace: &SpatialTrace<T>,
    present: &[bool],
    scenes: usize,
    threshold: f64,
) -> Vec<Impact> {
    let ws = trace.weights.shape();
    assert!(
        ws.len() == 4 && scenes > 0 && ws[0].is_multiple_of(scenes) && ws[2] == ws[3],
        "impacts: weights {ws:?} are not [S·T, H, N, N] for {scenes} scenes"
    );
    let (s, n, t) = (scenes, ws[2], ws[0] / scenes);
    assert_eq!(
        present.len(),
        s * n * t,
        "impacts: presence mask of {} does not fit {s} scenes × {n} agents × {t} frames",
        present.len()
    );
    let h = ws[1];
    assert_eq!(
        trace.value_norms.shape(),
        [s * t, h, n],
        "impacts: value norms do not fit the weights {ws:?}"
    );
    let (alpha, norms) = (trace.weights.data(), trace.value_norms.data());
    let present = |si: usize, a: usize, f: usize| present[(si * n + a) * t + f];
    let mut out = Vec::new();
    for si in 0..s {
        for f in 0..t {
            let g = si * t + f;
            for i in (0..n).filter(|&i| present(si, i, f)) {
                let raw: Vec<(usize, f64)> = (0..n)
                    .filter(|&j| j != i && present(si, j, f))
                    .map(|j| {
                        let v: f64 = (0..h)
                            .map(|hh| {
                                let a = alpha[((g * h + hh) * n + i) * n + j].to_f64();
                                a * norms[(g * h + hh) * n + j].to_f64()
                            })
                            .sum();
                        (j, v)
                    })
                    .collect();
                let total: f64 = raw.iter().map(|r| r.1).sum();
                if total <= 0.0 {
                    continue;
                }
                out.extend(
                    raw.into_iter()
                        .map(|(j, v)| (j, v / total))
                        .filter(|&(_, v)| v >= threshold)
                        .map(|(j, impact)| Impact {
                            scene: si,
                            frame: f,
                            i,
                            j,
                            impact,
                        }),
                );
            }
        }
    }
    out
}

/// One agent's K predicted world trajectories and their probabilities.
pub type PredictedModes = (Vec<Vec<[f64; 2]>>, Vec<f64>);

/// A window explained: every agent's predictions and the links of one spatial layer.
#[derive(Clone, Debug)]
pub struct Explanation {
    /// Agent ids in slot order (the `i`, `j` of the impacts index this).
    pub ids: Vec<i64>,
    /// Per slot: whether the agent is scored (present in every frame).
    pub target: Vec<bool>,
    /// Per slot: observed world positions (`None` where absent).
    pub history: Vec<Vec<Option<[f64; 2]>>>,
    /// Per slot: true future world positions (`None` where absent).
    pub future: Vec<Vec<Option<[f64; 2]>>>,
    /// Per slot: K predicted world trajectories and their probabilities (every agent is
    /// decoded).
    pub modes: Vec<PredictedModes>,
    /// The links (scene 0), `i`/`j` slots.
    pub impacts: Vec<Impact>,
    /// Observed frames.
    pub obs: usize,
}

/// Runs the model on one window, decoding every agent, and reads `layer`'s impacts.
/// Returns `None` when the model has no spatial attention (nothing to explain).
pub fn explain_window(
    model: &RankFormer,
    store: &ParamStore<f32>,
    window: &Window,
    scene_config: &SceneConfig,
    layer: SpatialLayer,
    threshold: f64,
) -> Option<Explanation> {
    let sc = scene(window, scene_config, 0.0);
    let b = batch(&[&sc], None);
    let x = ModelInput::<f32>::for_model(&b, Decode::All, model.config());
    let tape = Tape::no_grad();
    let p = store.bind(&tape, Mode::Eval);
    let (y, trace) = model.forward_traced(&p, &x, Some(layer));
    let trace = trace?;
    let links = impacts(&trace, &x, threshold);
    let pred: WindowPrediction = unpack(&b, &x, y.traj.value(), y.log_probs.value())
        .into_iter()
        .next()
        .unwrap_or_default();
    let ids = b.meta[0].2.clone();
    let by_id = |id: i64| window.agents.iter().find(|a| a.id == id);
    let obs = scene_config.obs;
    let history = ids
        .iter()
        .map(|&id| by_id(id).map_or_else(Vec::new, |a| a.positions[..obs].to_vec()))
        .collect();
    let future = ids
        .iter()
        .map(|&id| by_id(id).map_or_else(Vec::new, |a| a.positions[obs..].to_vec()))
        .collect();
    let target = ids
        .iter()
        .map(|&id| by_id(id).is_some_and(|a| a.target))
        .collect();
    // Decoded agents come in slot order; move their modes to world coordinates.
    let modes = ids
        .iter()
        .map(|&id| {
            pred.ids.iter().position(|&d| d == id).map_or_else(
                || (Vec::new(), Vec::new()),
                |m| {
                    let o = pred.origins[m];
                    let world = pred.agents[m]
                        .modes
                        .iter()
                        .map(|tr| tr.iter().map(|q| [q[0] + o[0], q[1] + o[1]]).collect())
                        .collect();
                    (world, pred.agents[m].probs.clone())
                },
            )
        })
        .collect();
    Some(Explanation {
        ids,
        target,
        history,
        future,
        modes,
        impacts: links,
        obs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use autograd::Tensor;

    /// One scene, one frame, three agents, one head: `α_0· = [0.5, 0.3, 0.2]`, `||v|| =
    /// [1, 2, 1]` give raw impacts 0.6 and 0.2 on agent 0, normalised 0.75 and 0.25.
    #[test]
    fn impacts_weigh_attention_by_value_norm_and_normalise_without_self() {
        let weights = Tensor::from_vec(
            vec![0.5, 0.3, 0.2, 0.1, 0.8, 0.1, 0.25, 0.25, 0.5],
            &[1, 1, 3, 3],
        );
        let value_norms = Tensor::from_vec(vec![1.0, 2.0, 1.0], &[1, 1, 3]);
        let trace = SpatialTrace::<f64> {
            weights,
            value_norms,
        };
        let links = impacts_on_grid(&trace, &[true, true, true], 1, 0.0);
        let of = |i: usize, j: usize| links.iter().find(|l| l.i == i && l.j == j).unwrap().impact;
        assert!((of(0, 1) - 0.75).abs() < 1e-12 && (of(0, 2) - 0.25).abs() < 1e-12);
        // Agent 1: 0.1·1 and 0.1·1 → one half each; agent 2: 0.25·1 and 0.25·2 → 1/3, 2/3.
        assert!((of(1, 0) - 0.5).abs() < 1e-12 && (of(1, 2) - 0.5).abs() < 1e-12);
        assert!((of(2, 0) - 1.0 / 3.0).abs() < 1e-12 && (of(2, 1) - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(links.len(), 6);
        // A threshold drops the weak links; an absent agent neither gives nor takes.
        assert_eq!(
            impacts_on_grid(&trace, &[true, true, true], 1, 0.3).len(),
            5
        );
        let without_2 = impacts_on_grid(&trace, &[true, true, false], 1, 0.0);
        assert_eq!(without_2.len(), 2);
        assert!(without_2.iter().all(|l| (l.impact - 1.0).abs() < 1e-12));
    }
}
