//! Several scenes padded into `[scenes, agents, frames, features]` arrays with masks.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::scene::{STATE_DIM, Scene, Transform};

/// Padded arrays of several scenes. Agent slot `a` of scene `s` is real where
/// `agent_mask[s·N + a]`; targets come first in every scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    /// Scenes `S`.
    pub scenes: usize,
    /// Agent slots per scene `N` (the largest kept agent count).
    pub agents: usize,
    /// Observed frames.
    pub obs: usize,
    /// Predicted frames.
    pub pred: usize,
    /// `[S, N, obs, 7]` world-frame states.
    pub world: Vec<f32>,
    /// `[S, N, obs, 7]` agent-local states.
    pub local: Vec<f32>,
    /// `[S, N, obs]` presence.
    pub obs_mask: Vec<bool>,
    /// `[S, N]` real agent slots.
    pub agent_mask: Vec<bool>,
    /// `[S, N]` scored agents.
    pub target: Vec<bool>,
    /// `[S, N]` last observed frame index.
    pub last_obs: Vec<usize>,
    /// `[S, N, 2]` local-frame origins.
    pub origin: Vec<[f64; 2]>,
    /// `[S, N, pred, 2]` futures in the local frame.
    pub future: Vec<f32>,
    /// `[S, N, pred]` future presence.
    pub future_mask: Vec<bool>,
    /// `(file, start frame, agent ids)` of each scene.
    pub meta: Vec<(String, i64, Vec<i64>)>,
}

/// Pads scenes into one batch, keeping at most `max_agents` agents per scene: context agents
/// beyond the cap are dropped (those seen last first), targets never are.
///
/// # Panics
/// If `scenes` is empty or the scenes disagree on `obs`/`pred`.
#[track_caller]
pub fn batch(scenes: &[&Scene], max_agents: Option<usize>) -> Batch {
    assert!(!scenes.is_empty(), "batch: no scenes");
    let (obs, pred) = (scenes[0].obs, scenes[0].pred);
    assert!(
        scenes.iter().all(|s| s.obs == obs && s.pred == pred),
        "batch: scenes disagree on observed/predicted frames"
    );
    let kept: Vec<usize> = scenes
        .iter()
        .map(|s| {
            let targets = s.target.iter().filter(|&&t| t).count();
            max_agents.map_or(s.ids.len(), |cap| s.ids.len().min(cap.max(targets)))
        })
        .collect();
    let n = kept.iter().copied().max().unwrap_or(0);
    let sn = scenes.len() * n;
    let mut b = Batch {
        scenes: scenes.len(),
        agents: n,
        obs,
        pred,
        world: vec![0.0; sn * obs * STATE_DIM],
        local: vec![0.0; sn * obs * STATE_DIM],
        obs_mask: vec![false; sn * obs],
        agent_mask: vec![false; sn],
        target: vec![false; sn],
        last_obs: vec![0; sn],
        origin: vec![[0.0, 0.0]; sn],
        future: vec![0.0; sn * pred * 2],
        future_mask: vec![false; sn * pred],
        meta: Vec::with_capacity(scenes.len()),
    };
    for (si, (s, &k)) in scenes.iter().zip(&kept).enumerate() {
        let slot = si * n;
        let st = obs * STATE_DIM;
        b.world[slot * st..(slot + k) * st].copy_from_slice(&s.world[..k * st]);
        b.local[slot * st..(slot + k) * st].copy_from_slice(&s.local[..k * st]);
        b.obs_mask[slot * obs..(slot + k) * obs].copy_from_slice(&s.obs_mask[..k * obs]);
        b.agent_mask[slot..slot + k].fill(true);
        b.target[slot..slot + k].copy_from_slice(&s.target[..k]);
        b.last_obs[slot..slot + k].copy_from_slice(&s.last_obs[..k]);
        b.origin[slot..slot + k].copy_from_slice(&s.origin[..k]);
        b.future[slot * pred * 2..(slot + k) * pred * 2].copy_from_slice(&s.future[..k * pred * 2]);
        b.future_mask[slot * pred..(slot + k) * pred].copy_from_slice(&s.future_mask[..k * pred]);
        b.meta
            .push((s.file.clone(), s.start_frame, s.ids[..k].to_vec()));
    }
    b
}

/// A seeded permutation of `0..n` for one epoch (Fisher–Yates on ChaCha8 seeded by
/// `seed` and `epoch`): the same seed and epoch always give the same order.
pub fn shuffled(n: usize, seed: u64, epoch: u64) -> Vec<usize> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ epoch.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let mut order: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        order.swap(i, rng.random_range(0..=i));
    }
    order
}

/// A random rotation angle for training augmentation, from a seeded stream.
pub fn rotation_angle(rng: &mut ChaCha8Rng) -> f64 {
    rng.random_range(0.0..std::f64::consts::TAU)
}

/// One training window's augmentation from a seeded stream: an angle when `rotate` (else
/// 0), then a fair coin for the reflection when `mirror` (else no reflection), then, when
/// `max_scale > 1`, a scale factor log-uniform in `[1/max_scale, max_scale]` (else 1).
/// Nothing is drawn for what is off, so a run without augmentation draws nothing.
pub fn augmentation(rng: &mut ChaCha8Rng, rotate: bool, mirror: bool, max_scale: f64) -> Transform {
    let rotation = if rotate { rotation_angle(rng) } else { 0.0 };
    let mirror = mirror && rng.random_bool(0.5);
    let scale = if max_scale > 1.0 {
        let reach = max_scale.ln();
        rng.random_range(-reach..reach).exp()
    } else {
        1.0
    };
    Transform {
        rotation,
        mirror,
        scale,
    }
}

/// Whether one training window is played backwards ([`crate::reversal`]): a coin of
/// probability `p` from the seeded stream, drawn only when `p > 0` (so a run without time
/// reversal draws what it drew before the option existed).
pub fn reversal(rng: &mut ChaCha8Rng, p: f64) -> bool {
    p > 0.0 && rng.random_bool(p.min(1.0))
}

/// One training window's pace ([`crate::pace`]): when `max_pace > 1`, one of the
/// [`PACE_LEVELS`](crate::pace::PACE_LEVELS) levels drawn evenly from the seeded stream, as
/// an index into [`pace_rates`](crate::pace::pace_rates) (`None` for the recorded pace);
/// nothing is drawn when `max_pace` is 1, so a run without it draws what it drew before
/// the option existed.
pub fn pace_level(rng: &mut ChaCha8Rng, max_pace: f64) -> Option<usize> {
    if max_pace <= 1.0 {
        return None;
    }
    let middle = crate::pace::PACE_LEVELS / 2;
    let level = rng.random_range(0..crate::pace::PACE_LEVELS);
    match level.cmp(&middle) {
        std::cmp::Ordering::Less => Some(level),
        std::cmp::Ordering::Equal => None,
        std::cmp::Ordering::Greater => Some(level - 1),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{SceneConfig, scene};
    use crate::window::{Window, WindowAgent};

    fn window(targets: usize, context: usize) -> Window {
        let mut agents = Vec::new();
        for id in 0..(targets + context) as i64 {
            let target = (id as usize) < targets;
            let positions = (0..5)
                .map(|t| {
                    if target || t == 1 {
                        Some([t as f64, id as f64])
                    } else {
                        None
                    }
                })
                .collect();
            agents.push(WindowAgent {
                id,
                positions,
                target,
            });
        }
        Window {
            file: "f.txt".into(),
            frames: (0..5).collect(),
            agents,
        }
    }

    #[test]
    fn cap_drops_context_never_targets_and_pads() {
        let cfg = SceneConfig {
            obs: 2,
            dt: 1.0,
            ..Default::default()
        };
        let a = scene(&window(3, 4), &cfg, 0.0);
        let b = scene(&window(1, 1), &cfg, 0.0);
        let batch = batch(&[&a, &b], Some(2));
        assert_eq!((batch.scenes, batch.agents), (2, 3));
        assert_eq!(batch.agent_mask, vec![true, true, true, true, true, false]);
        assert_eq!(batch.target, vec![true, true, true, true, false, false]);
        assert_eq!(batch.meta[0].2, vec![0, 1, 2]);
        assert_eq!(batch.meta[1].2, vec![0, 1]);
    }

    #[test]
    fn pace_levels_are_drawn_evenly_and_only_when_on() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut untouched = ChaCha8Rng::seed_from_u64(3);
        assert_eq!(pace_level(&mut rng, 1.0), None);
        assert_eq!(rng.random::<u64>(), untouched.random::<u64>());
        let mut counts = [0usize; crate::pace::PACE_LEVELS];
        for _ in 0..7000 {
            match pace_level(&mut rng, 1.6) {
                None => counts[3] += 1,
                Some(i) if i < 3 => counts[i] += 1,
                Some(i) => counts[i + 1] += 1,
            }
        }
        assert!(
            counts.iter().all(|&c| (850..1150).contains(&c)),
            "{counts:?}"
        );
    }

    #[test]
    fn shuffles_are_seeded_permutations() {
        let a = shuffled(50, 7, 3);
        assert_eq!(a, shuffled(50, 7, 3));
        assert_ne!(a, shuffled(50, 7, 4));
        let mut s = a.clone();
        s.sort_unstable();
        assert_eq!(s, (0..50).collect::<Vec<_>>());
    }
}
