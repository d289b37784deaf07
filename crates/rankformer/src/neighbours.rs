//! The decoder's view of the neighbours: for each decoded agent, its nearest agents at its
//! last observed frame, their position and motion expressed in the agent's own frame.

use autograd::{Float, Tensor};
use trajdata::scene::STATE_DIM;

use crate::input::ModelInput;

/// Width of one neighbour's relative features: `Δp` (2), `Δv` (2), the neighbour's own
/// velocity (2), all in the decoded agent's frame, and the distance `|Δp|`.
pub(crate) const NEIGHBOUR_DIM: usize = 7;

/// The nearest neighbours of every decoded agent, padded to `slots` per agent.
pub(crate) struct Neighbours<T> {
    /// `[M, slots, 7]` relative features (zeros in padding slots).
    pub features: Tensor<T>,
    /// `[M, slots]`, `true` where a slot holds no neighbour.
    pub padding: Tensor<bool>,
    /// `[M·slots]` flat scene slot `s·N + j` of each neighbour (the agent itself for
    /// padding, so the index is always valid; padding is masked).
    pub slot: Vec<usize>,
}

/// For each decoded agent `i` (scene `s`, last observed frame `t_i`): the agents `j ≠ i` of
/// its scene present at `t_i`, nearest first (ties by slot), at most `slots`, with
/// `R_i·(p_j − p_i)`, `R_i·(v_j − v_i)`, `R_i·v_j` and `|p_j − p_i|`, where `R_i` turns world
/// axes into `i`'s frame. Reads observed frames only.
pub(crate) fn nearest_neighbours<T: Float>(input: &ModelInput<T>, slots: usize) -> Neighbours<T> {
    let (n, t, m) = (input.agents, input.obs, input.real_agents());
    let world = input.world.data();
    let state = |slot: usize, ti: usize| {
        let at = (slot * t + ti) * STATE_DIM;
        let s = &world[at..at + STATE_DIM];
        [s[0], s[1], s[2], s[3]].map(|v| v.to_f64())
    };
    let mut features = vec![T::ZERO; m * slots * NEIGHBOUR_DIM];
    let mut padding = vec![true; m * slots];
    let mut slot_of = vec![0; m * slots];
    for (mi, &slot) in input.real.iter().enumerate() {
        let (scene, ti) = (slot / n, input.last_obs[mi]);
        let own = state(slot, ti);
        let (sin, cos) = (-input.frame_angle[slot]).sin_cos();
        let unit = input.frame_scale[slot];
        let turn = |x: f64, y: f64| [(cos * x - sin * y) / unit, (sin * x + cos * y) / unit];
        let mut found: Vec<(f64, usize, [f64; 4])> = (0..n)
            .map(|j| scene * n + j)
            .filter(|&js| js != slot && input.obs_mask[js * t + ti])
            .map(|js| {
                let other = state(js, ti);
                let (dx, dy) = (other[0] - own[0], other[1] - own[1]);
                (dx.hypot(dy), js, other)
            })
            .collect();
        found.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for (q, &(dist, js, other)) in found.iter().take(slots).enumerate() {
            let dp = turn(other[0] - own[0], other[1] - own[1]);
            let dv = turn(other[2] - own[2], other[3] - own[3]);
            let v = turn(other[2], other[3]);
            let row = [dp[0], dp[1], dv[0], dv[1], v[0], v[1], dist / unit];
            let at = (mi * slots + q) * NEIGHBOUR_DIM;
            for (c, value) in row.into_iter().enumerate() {
                features[at + c] = T::from_f64(value);
            }
            padding[mi * slots + q] = false;
            slot_of[mi * slots + q] = js;
        }
        for q in found.len().min(slots)..slots {
            slot_of[mi * slots + q] = slot;
        }
    }
    Neighbours {
        features: Tensor::from_vec(features, &[m, slots, NEIGHBOUR_DIM]),
        padding: Tensor::from_vec(padding, &[m, slots]),
        slot: slot_of,
    }
}
