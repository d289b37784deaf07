//! Mirror averaging at inference (not in the paper; `model.mirror_average`).
//!
//! A walker's world has no handedness, and training already reflects half of the scenes
//! (`train.mirror`), but a trained network is only approximately equivariant to the
//! reflection. Averaging makes it exactly so: the window is predicted as it is and reflected
//! (`y → −y` about the scene's reference), the reflected predictions are reflected back, each
//! mode of the direct pass is paired with the nearest distinct mode of the reflected one, and
//! each pair is averaged — paths point by point, probabilities arithmetically. It reads the
//! observed frames only (both passes do), and costs a second forward pass.

use trajdata::metrics::AgentPrediction;

use crate::predict::WindowPrediction;

/// Reflects a path given in the translated local frame (world axes) across its x axis.
pub fn reflect(path: &[[f64; 2]]) -> Vec<[f64; 2]> {
    path.iter().map(|p| [p[0], -p[1]]).collect()
}

fn mean_distance(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    let n = a.len().max(1) as f64;
    a.iter()
        .zip(b)
        .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
        .sum::<f64>()
        / n
}

/// Pairs every mode of `a` with a distinct mode of `b`: `pairs[i]` is the mode of `b` that
/// mode `i` of `a` is averaged with. Greedy on the mean point distance (the closest of the
/// pairs still free first; ties to the lower indices), so the pairing of `(a, b)` is the
/// pairing of `(b, a)` turned around.
///
/// # Panics
/// If `a` and `b` hold different numbers of modes.
#[track_caller]
pub fn pair_modes(a: &[Vec<[f64; 2]>], b: &[Vec<[f64; 2]>]) -> Vec<usize> {
    assert_eq!(
        a.len(),
        b.len(),
        "pair_modes: {} modes against {}",
        a.len(),
        b.len()
    );
    let k = a.len();
    let mut candidates: Vec<(f64, usize, usize)> = (0..k)
        .flat_map(|i| (0..k).map(move |j| (i, j)))
        .map(|(i, j)| (mean_distance(&a[i], &b[j]), i, j))
        .collect();
    candidates.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));
    let mut pairs = vec![usize::MAX; k];
    let mut taken = vec![false; k];
    for (_, i, j) in candidates {
        if pairs[i] == usize::MAX && !taken[j] {
            pairs[i] = j;
            taken[j] = true;
        }
    }
    pairs
}

/// One agent's averaged prediction: `direct` and `reflected_back` (the reflected pass's
/// prediction, already reflected back) paired by [`pair_modes`] and averaged.
pub fn average_agent(
    direct: &AgentPrediction,
    reflected_back: &AgentPrediction,
) -> AgentPrediction {
    let pairs = pair_modes(&direct.modes, &reflected_back.modes);
    let modes = pairs
        .iter()
        .enumerate()
        .map(|(i, &j)| {
            direct.modes[i]
                .iter()
                .zip(&reflected_back.modes[j])
                .map(|(p, q)| [(p[0] + q[0]) / 2.0, (p[1] + q[1]) / 2.0])
                .collect()
        })
        .collect();
    let probs = pairs
        .iter()
        .enumerate()
        .map(|(i, &j)| (direct.probs[i] + reflected_back.probs[j]) / 2.0)
        .collect();
    AgentPrediction { modes, probs }
}

/// Turns the reflected pass's modes back into the direct pass's frame (only the modes:
/// [`average_window`] keeps the direct pass's truths, origins, ids and flags).
pub fn reflect_back(mut reflected: WindowPrediction) -> WindowPrediction {
    for agent in &mut reflected.agents {
        for mode in &mut agent.modes {
            *mode = reflect(mode);
        }
    }
    reflected
}

/// A window's mirror-averaged prediction from its direct pass and its reflected pass
/// (already [`reflect_back`]-ed).
///
/// # Panics
/// If the two passes decoded different agents (a programmer error: both come from one
/// window).
#[track_caller]
pub fn average_window(
    direct: WindowPrediction,
    reflected_back: &WindowPrediction,
) -> WindowPrediction {
    assert_eq!(
        direct.ids, reflected_back.ids,
        "average_window: the two passes decoded different agents"
    );
    let agents = direct
        .agents
        .iter()
        .zip(&reflected_back.agents)
        .map(|(a, b)| average_agent(a, b))
        .collect();
    WindowPrediction { agents, ..direct }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(dx: f64, dy: f64) -> Vec<[f64; 2]> {
        (1..=3).map(|t| [dx * t as f64, dy * t as f64]).collect()
    }

    #[test]
    fn pairs_each_mode_with_its_nearest_free_mode() {
        let a = vec![line(1.0, 0.0), line(0.0, 1.0), line(-1.0, 0.0)];
        let b = vec![line(0.0, 1.1), line(-1.0, 0.1), line(1.0, -0.1)];
        assert_eq!(pair_modes(&a, &b), vec![2, 0, 1]);
        assert_eq!(pair_modes(&b, &a), vec![1, 2, 0]);
    }

    #[test]
    fn pairs_form_a_permutation_even_when_one_mode_is_nearest_to_all() {
        let a = vec![line(1.0, 0.0), line(1.0, 0.01), line(1.0, 0.02)];
        let b = vec![line(1.0, 0.0), line(5.0, 5.0), line(-5.0, 5.0)];
        let mut p = pair_modes(&a, &b);
        p.sort_unstable();
        assert_eq!(p, vec![0, 1, 2]);
    }

    #[test]
    fn averages_paired_paths_and_probabilities() {
        let direct = AgentPrediction {
            modes: vec![line(1.0, 0.0), line(0.0, 1.0)],
            probs: vec![0.7, 0.3],
        };
        let back = AgentPrediction {
            modes: vec![line(0.0, 1.2), line(1.0, 0.2)],
            probs: vec![0.4, 0.6],
        };
        let avg = average_agent(&direct, &back);
        assert!((avg.probs[0] - 0.65).abs() < 1e-12);
        assert!((avg.probs[1] - 0.35).abs() < 1e-12);
        assert!((avg.modes[0][2][1] - 0.3).abs() < 1e-12);
        assert!((avg.modes[1][0][1] - 1.1).abs() < 1e-12);
    }

    #[test]
    fn reflection_is_an_involution_that_flips_the_lateral_axis() {
        let p = vec![[1.0, 2.0], [-3.0, -4.0]];
        assert_eq!(reflect(&p), vec![[1.0, -2.0], [-3.0, 4.0]]);
        assert_eq!(reflect(&reflect(&p)), p);
    }
}
