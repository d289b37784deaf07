//! Model inputs of one window: motion states from observed frames only.
//!
//! Per agent and observed frame the state is `s = (x, y, vx, vy, ax, ay, heading)`:
//! velocity by a backward difference `(p_t − p_{t−1})/dt` (a forward difference inside the
//! observed frames at the first frame an agent is seen, 0 if it is seen once), acceleration
//! the same way from velocities, heading `atan2(vy, vx)` (0 at rest). Nothing reads a frame
//! after the last observed one. Positions are taken relative to a reference point that also
//! comes from observed frames only.

use serde::Serialize;

use crate::window::Window;

/// Width of a motion state.
pub const STATE_DIM: usize = 7;

/// What positions are relative to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Reference {
    /// Each agent's own last observed position (agent-centric).
    Agent,
    /// The mean of the last observed positions of the agents present at the last observed
    /// frame (scene-centric; one origin for the window).
    Scene,
}

/// A window as arrays: `n` agents (targets first, then context, each by ascending id).
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Source file name.
    pub file: String,
    /// First frame id of the window.
    pub start_frame: i64,
    /// Agent ids.
    pub ids: Vec<i64>,
    /// Whether each agent is scored.
    pub target: Vec<bool>,
    /// Observed frames.
    pub obs: usize,
    /// Predicted frames.
    pub pred: usize,
    /// `[n, obs, 7]` states in world coordinates (what pairwise `Δs_ij` is built from).
    pub world: Vec<f32>,
    /// `[n, obs, 7]` states with positions relative to `origin` of the agent.
    pub local: Vec<f32>,
    /// `[n, obs]` presence.
    pub obs_mask: Vec<bool>,
    /// Index of each agent's last observed frame.
    pub last_obs: Vec<usize>,
    /// `[n, 2]` origin of each agent's local frame (world coordinates).
    pub origin: Vec<[f64; 2]>,
    /// `[n, pred, 2]` future positions relative to the origin (zeros where absent).
    pub future: Vec<f32>,
    /// `[n, pred]` presence in the future.
    pub future_mask: Vec<bool>,
}

/// Settings of the state computation.
#[derive(Clone, Copy, Debug)]
pub struct SceneConfig {
    /// Observed frames.
    pub obs: usize,
    /// Seconds between frames (0.4 for ETH/UCY).
    pub dt: f64,
    /// Reference point of the local frame.
    pub reference: Reference,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            obs: 8,
            dt: 0.4,
            reference: Reference::Agent,
        }
    }
}

/// Differences of a sequence with gaps: backward where the previous entry exists, else
/// forward where the next exists (inside the slice), else zero.
fn differences(values: &[Option<[f64; 2]>], dt: f64) -> Vec<Option<[f64; 2]>> {
    (0..values.len())
        .map(|t| {
            let cur = values[t]?;
            let pair = match (
                t.checked_sub(1).and_then(|p| values[p]),
                values.get(t + 1).copied().flatten(),
            ) {
                (Some(prev), _) => Some((prev, cur)),
                (None, Some(next)) => Some((cur, next)),
                (None, None) => None,
            };
            Some(pair.map_or([0.0, 0.0], |(a, b)| {
                [(b[0] - a[0]) / dt, (b[1] - a[1]) / dt]
            }))
        })
        .collect()
}

/// How a window is moved before its arrays are built (training augmentation; the identity for
/// validation, test and prediction). Applied about the scene's reference point in this order:
/// the reflection, the scaling, the turn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform {
    /// Radians the whole scene is turned by.
    pub rotation: f64,
    /// Whether the scene is reflected across the horizontal line through its reference
    /// point (`y → −y`: a walker's world has no handedness).
    pub mirror: bool,
    /// Factor every length is multiplied by (so every speed and acceleration too, the frame
    /// interval being fixed): the same scene walked faster or slower. 1 leaves it as it is.
    pub scale: f64,
}

impl Transform {
    /// No change.
    pub const IDENTITY: Self = Self {
        rotation: 0.0,
        mirror: false,
        scale: 1.0,
    };

    /// A turn by `rotation` radians and nothing else.
    pub fn rotation(rotation: f64) -> Self {
        Self {
            rotation,
            ..Self::IDENTITY
        }
    }

    /// A reflection when `mirror` and nothing else.
    pub fn mirror(mirror: bool) -> Self {
        Self {
            mirror,
            ..Self::IDENTITY
        }
    }
}

impl Default for Transform {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// Builds the arrays of a window. `rotation` (radians) turns the whole scene about its
/// reference first (training augmentation; pass 0 for validation and test).
pub fn scene(window: &Window, config: &SceneConfig, rotation: f64) -> Scene {
    scene_transformed(window, config, &Transform::rotation(rotation))
}

/// [`scene`] with the whole scene first moved as `transform` says, about the mean of the last
/// observed positions of the agents present at the last observed frame.
pub fn scene_transformed(window: &Window, config: &SceneConfig, transform: &Transform) -> Scene {
    let obs = config.obs;
    let len = window.frames.len();
    let pred = len - obs;
    let mut order: Vec<usize> = (0..window.agents.len()).collect();
    order.sort_by_key(|&i| (!window.agents[i].target, window.agents[i].id));
    let last_obs: Vec<usize> = order
        .iter()
        .map(|&i| {
            (0..obs)
                .rev()
                .find(|&t| window.agents[i].positions[t].is_some())
                .expect("every agent of a window is observed at least once")
        })
        .collect();
    let last_pos: Vec<[f64; 2]> = order
        .iter()
        .zip(&last_obs)
        .map(|(&i, &t)| window.agents[i].positions[t].unwrap())
        .collect();
    let present_last: Vec<[f64; 2]> = order
        .iter()
        .filter_map(|&i| window.agents[i].positions[obs - 1])
        .collect();
    let scene_origin = if present_last.is_empty() {
        last_pos[0]
    } else {
        let n = present_last.len() as f64;
        [
            present_last.iter().map(|p| p[0]).sum::<f64>() / n,
            present_last.iter().map(|p| p[1]).sum::<f64>() / n,
        ]
    };
    let (sin, cos) = transform.rotation.sin_cos();
    let turn = |p: [f64; 2]| {
        let c = transform.scale;
        let (dx, dy) = (c * (p[0] - scene_origin[0]), c * (p[1] - scene_origin[1]));
        let dy = if transform.mirror { -dy } else { dy };
        [
            scene_origin[0] + cos * dx - sin * dy,
            scene_origin[1] + sin * dx + cos * dy,
        ]
    };
    let n = order.len();
    let mut s = Scene {
        file: window.file.clone(),
        start_frame: window.start_frame(),
        ids: order.iter().map(|&i| window.agents[i].id).collect(),
        target: order.iter().map(|&i| window.agents[i].target).collect(),
        obs,
        pred,
        world: vec![0.0; n * obs * STATE_DIM],
        local: vec![0.0; n * obs * STATE_DIM],
        obs_mask: vec![false; n * obs],
        last_obs,
        origin: Vec::with_capacity(n),
        future: vec![0.0; n * pred * 2],
        future_mask: vec![false; n * pred],
    };
    for (a, &i) in order.iter().enumerate() {
        let track: Vec<Option<[f64; 2]>> = window.agents[i]
            .positions
            .iter()
            .map(|p| p.map(turn))
            .collect();
        let seen = &track[..obs];
        let origin = match config.reference {
            Reference::Agent => seen[s.last_obs[a]].unwrap(),
            Reference::Scene => scene_origin,
        };
        s.origin.push(origin);
        let vel = differences(seen, config.dt);
        let acc = differences(&vel, config.dt);
        for t in 0..obs {
            let (Some(p), Some(v), Some(ac)) = (seen[t], vel[t], acc[t]) else {
                continue;
            };
            let heading = if v == [0.0, 0.0] {
                0.0
            } else {
                v[1].atan2(v[0])
            };
            let base = (a * obs + t) * STATE_DIM;
            let world = [p[0], p[1], v[0], v[1], ac[0], ac[1], heading];
            let local = [
                p[0] - origin[0],
                p[1] - origin[1],
                v[0],
                v[1],
                ac[0],
                ac[1],
                heading,
            ];
            for k in 0..STATE_DIM {
                s.world[base + k] = world[k] as f32;
                s.local[base + k] = local[k] as f32;
            }
            s.obs_mask[a * obs + t] = true;
        }
        for t in 0..pred {
            if let Some(p) = track[obs + t] {
                s.future[(a * pred + t) * 2] = (p[0] - origin[0]) as f32;
                s.future[(a * pred + t) * 2 + 1] = (p[1] - origin[1]) as f32;
                s.future_mask[a * pred + t] = true;
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::window::WindowAgent;

    fn window(track: impl Fn(usize) -> Option<[f64; 2]>) -> Window {
        Window {
            file: "w.txt".into(),
            frames: (0..6).map(|f| f * 10).collect(),
            agents: vec![
                WindowAgent {
                    id: 7,
                    positions: (0..6).map(|t| Some([t as f64, 0.0])).collect(),
                    target: true,
                },
                WindowAgent {
                    id: 3,
                    positions: (0..6).map(&track).collect(),
                    target: false,
                },
            ],
        }
    }

    #[test]
    fn states_use_backward_differences_and_targets_come_first() {
        let w = window(|t| {
            if t == 0 || t >= 2 {
                None
            } else {
                Some([0.0, 2.0])
            }
        });
        let cfg = SceneConfig {
            obs: 3,
            dt: 0.5,
            reference: Reference::Agent,
        };
        let s = scene(&w, &cfg, 0.0);
        assert_eq!(s.ids, vec![7, 3]);
        // Agent 7 at t=2: position 2 → local 0, v = 1/0.5 = 2, a = 0.
        let at = |a: usize, t: usize| &s.local[(a * 3 + t) * STATE_DIM..][..STATE_DIM];
        assert_eq!(at(0, 2), &[0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0]);
        // First frame: forward difference inside the observed frames.
        assert_eq!(at(0, 0)[2], 2.0);
        // Agent 3 seen once: velocity 0, only frame 1 valid.
        assert_eq!(&s.obs_mask[3..6], &[false, true, false]);
        assert_eq!(s.last_obs, vec![2, 1]);
        assert_eq!(at(1, 1), &[0.0; 7]);
        assert_eq!(&s.future[..6], &[1.0, 0.0, 2.0, 0.0, 3.0, 0.0]);
        assert_eq!(&s.future_mask[3..], &[false, false, false]);
    }

    #[test]
    fn inputs_never_depend_on_future_frames() {
        let cfg = SceneConfig {
            obs: 3,
            dt: 0.4,
            reference: Reference::Scene,
        };
        let a = scene(&window(|t| Some([t as f64, 1.0])), &cfg, 0.0);
        let b = scene(
            &window(|t| {
                if t < 3 {
                    Some([t as f64, 1.0])
                } else {
                    Some([50.0, -9.0])
                }
            }),
            &cfg,
            0.0,
        );
        assert_eq!(
            (&a.world, &a.local, &a.obs_mask, &a.origin),
            (&b.world, &b.local, &b.obs_mask, &b.origin)
        );
        assert_ne!(a.future, b.future);
    }

    #[test]
    fn mirror_reflects_positions_velocities_and_futures_across_the_reference() {
        let cfg = SceneConfig {
            obs: 3,
            dt: 1.0,
            reference: Reference::Scene,
        };
        let w = window(|t| Some([t as f64, 1.0 + 0.5 * t as f64]));
        let (a, b) = (
            scene(&w, &cfg, 0.0),
            scene_transformed(&w, &cfg, &Transform::mirror(true)),
        );
        for (sa, sb) in a.local.chunks(STATE_DIM).zip(b.local.chunks(STATE_DIM)) {
            // x, vx, ax unchanged; y, vy, ay negated; heading negated.
            for c in [0, 2, 4] {
                assert_eq!(sa[c], sb[c]);
            }
            for c in [1, 3, 5, 6] {
                assert_eq!(sa[c], -sb[c]);
            }
        }
        for (fa, fb) in a.future.chunks(2).zip(b.future.chunks(2)) {
            assert_eq!((fa[0], fa[1]), (fb[0], -fb[1]));
        }
        // The reference point itself does not move.
        assert_eq!(a.origin, b.origin);
    }

    #[test]
    fn rotation_turns_the_scene_about_its_reference() {
        let cfg = SceneConfig {
            obs: 3,
            dt: 1.0,
            reference: Reference::Agent,
        };
        let s = scene(
            &window(|t| Some([t as f64, 1.0])),
            &cfg,
            std::f64::consts::FRAC_PI_2,
        );
        // Agent 7 moves along +x at 1/s; after a quarter turn it moves along +y.
        let v = &s.local[2 * STATE_DIM + 2..2 * STATE_DIM + 4];
        assert!((v[0]).abs() < 1e-6 && (v[1] - 1.0).abs() < 1e-6, "{v:?}");
        assert!((s.future[1] - 1.0).abs() < 1e-6 && s.future[0].abs() < 1e-6);
    }

    #[test]
    fn scaling_multiplies_lengths_speeds_and_futures_about_the_reference() {
        let cfg = SceneConfig {
            obs: 3,
            dt: 0.5,
            reference: Reference::Scene,
        };
        let w = window(|t| Some([0.3 * t as f64, 1.0 + 0.5 * (t * t) as f64]));
        let scaled = Transform {
            scale: 1.75,
            ..Transform::IDENTITY
        };
        let (a, b) = (scene(&w, &cfg, 0.0), scene_transformed(&w, &cfg, &scaled));
        for (sa, sb) in a.local.chunks(STATE_DIM).zip(b.local.chunks(STATE_DIM)) {
            // Positions, velocities and accelerations ×1.75; the heading unchanged.
            for c in 0..6 {
                assert!((sb[c] - 1.75 * sa[c]).abs() < 1e-5, "{c}: {sa:?} {sb:?}");
            }
            assert!((sb[6] - sa[6]).abs() < 1e-6);
        }
        for (fa, fb) in a.future.iter().zip(&b.future) {
            assert!((fb - 1.75 * fa).abs() < 1e-5);
        }
        // The scene's reference point is the fixed point of the scaling.
        assert_eq!(a.origin, b.origin);
        assert_ne!(a.future, b.future);
    }
}
