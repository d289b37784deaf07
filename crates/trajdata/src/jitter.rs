//! Observation noise: a training augmentation that perturbs the observed positions a model
//! reads, so that it learns not to trust one noisy step of a hand-annotated track.
//!
//! Every observed position of every agent is moved by independent Gaussian noise, except
//! each agent's last `exact` observed positions (at least the last one): that point is the
//! origin of the agent's own frame and of its future, so keeping it leaves the targets
//! exactly as recorded (the noise reaches the velocities, accelerations and headings the
//! model reads, never the truth it is scored on). Keeping the last three keeps the velocity
//! and acceleration at the last observed frame, the backward differences a prediction leans
//! on most, as recorded too, so that only the older history is noisy. Future frames are
//! never touched. Only training windows are jittered.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use crate::window::Window;

/// The largest standard deviation [`jittered`] accepts, in the data's length units: far
/// beyond any annotation error of a pedestrian or vehicle track.
pub const MAX_SIGMA: f64 = 10.0;

/// One pair of independent standard normal draws (Box–Muller, from two uniforms of `rng`).
fn normal_pair(rng: &mut ChaCha8Rng) -> [f64; 2] {
    // 1 − u lies in (0, 1], so its logarithm is finite.
    let u: f64 = rng.random();
    let v: f64 = rng.random();
    let radius = (-2.0 * (1.0 - u).ln()).sqrt();
    let (sin, cos) = (std::f64::consts::TAU * v).sin_cos();
    [radius * cos, radius * sin]
}

/// `window` with Gaussian noise of standard deviation `sigma` (the data's length units, each
/// axis) added to every position of its first `obs` frames, each agent's last `exact`
/// observed positions excepted (the recorded ones: a frame where the agent is absent is
/// not counted). Agents are visited by ascending id and frames in order, one pair of draws
/// per moved position, so the result is a function of the window and the stream.
///
/// # Panics
/// If `sigma` is not a finite number in `[0, MAX_SIGMA]` or `exact` is 0 (a config checks
/// both first).
#[track_caller]
pub fn jittered(
    window: &Window,
    obs: usize,
    sigma: f64,
    exact: usize,
    rng: &mut ChaCha8Rng,
) -> Window {
    assert!(
        sigma.is_finite() && (0.0..=MAX_SIGMA).contains(&sigma),
        "jittered: sigma {sigma} must lie in [0, {MAX_SIGMA}]"
    );
    assert!(
        exact >= 1,
        "jittered: exact {exact} must keep at least the last position"
    );
    let mut out = window.clone();
    for agent in &mut out.agents {
        let seen = obs.min(agent.positions.len());
        // The first of the `exact` last recorded positions: everything before it moves.
        let Some(first_kept) = (0..seen)
            .rev()
            .filter(|&t| agent.positions[t].is_some())
            .take(exact)
            .last()
        else {
            continue;
        };
        for p in agent.positions[..first_kept].iter_mut().flatten() {
            let [dx, dy] = normal_pair(rng);
            p[0] += sigma * dx;
            p[1] += sigma * dy;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;
    use crate::window::WindowAgent;

    fn window() -> Window {
        let track = |id: i64, first: usize| WindowAgent {
            id,
            positions: (0..20)
                .map(|t| (t >= first).then_some([t as f64, id as f64]))
                .collect(),
            target: first == 0,
        };
        Window {
            file: "toy.txt".into(),
            frames: (0..20).collect(),
            agents: vec![track(1, 0), track(2, 3), track(3, 7)],
        }
    }

    #[test]
    fn only_observed_positions_before_the_last_move() {
        let w = window();
        let j = jittered(&w, 8, 0.1, 1, &mut ChaCha8Rng::seed_from_u64(4));
        for (a, b) in w.agents.iter().zip(&j.agents) {
            assert_eq!((a.id, a.target), (b.id, b.target));
            for t in 0..20 {
                let (p, q) = (a.positions[t], b.positions[t]);
                assert_eq!(p.is_some(), q.is_some(), "presence kept");
                if t >= 7 || p.is_none() {
                    // The last observed frame (7 for all three) and the future stay.
                    assert_eq!(p, q, "agent {} frame {t}", a.id);
                } else {
                    assert_ne!(p, q, "agent {} frame {t} should move", a.id);
                }
            }
        }
    }

    #[test]
    fn zero_sigma_is_the_window_and_the_noise_has_its_spread() {
        let w = window();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        assert_eq!(jittered(&w, 8, 0.0, 1, &mut rng), w);
        // Many draws: the moved coordinates have mean 0 and standard deviation sigma.
        let (sigma, mut d) = (0.3, Vec::new());
        for _ in 0..2000 {
            let j = jittered(&w, 8, sigma, 1, &mut rng);
            for (a, b) in w.agents.iter().zip(&j.agents) {
                for t in 0..7 {
                    if let (Some(p), Some(q)) = (a.positions[t], b.positions[t]) {
                        d.push(q[0] - p[0]);
                        d.push(q[1] - p[1]);
                    }
                }
            }
        }
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n;
        let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((sd / sigma - 1.0).abs() < 0.02, "sd {sd}");
    }

    #[test]
    fn the_same_stream_gives_the_same_window() {
        let w = window();
        let a = jittered(&w, 8, 0.2, 1, &mut ChaCha8Rng::seed_from_u64(9));
        let b = jittered(&w, 8, 0.2, 1, &mut ChaCha8Rng::seed_from_u64(9));
        let c = jittered(&w, 8, 0.2, 1, &mut ChaCha8Rng::seed_from_u64(10));
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    #[should_panic(expected = "sigma")]
    fn a_negative_sigma_is_refused() {
        jittered(&window(), 8, -1.0, 1, &mut ChaCha8Rng::seed_from_u64(0));
    }

    #[test]
    #[should_panic(expected = "exact")]
    fn keeping_no_position_is_refused() {
        jittered(&window(), 8, 0.1, 0, &mut ChaCha8Rng::seed_from_u64(0));
    }

    /// `exact` counts recorded positions: with frame 6 missing, the last three recorded
    /// observed positions of an agent are frames 7, 5 and 4, and frames 0–3 move.
    #[test]
    fn the_last_recorded_positions_are_kept_across_a_gap() {
        let mut w = window();
        w.agents[0].positions[6] = None;
        let j = jittered(&w, 8, 0.1, 3, &mut ChaCha8Rng::seed_from_u64(5));
        let (a, b) = (&w.agents[0], &j.agents[0]);
        for t in 0..20 {
            if t < 4 {
                assert_ne!(a.positions[t], b.positions[t], "frame {t} should move");
            } else {
                assert_eq!(a.positions[t], b.positions[t], "frame {t} should stay");
            }
        }
        // Agent 2 is seen from frame 3: frames 3 and 4 move, 5–7 stay; agent 3 (frame 7
        // only) has nothing to move.
        let (a, b) = (&w.agents[1], &j.agents[1]);
        for t in 3..8 {
            assert_eq!(
                a.positions[t] == b.positions[t],
                t >= 5,
                "agent 2 frame {t}"
            );
        }
        assert_eq!(w.agents[2], j.agents[2]);
        // Keeping more positions than an agent has keeps all of them.
        assert_eq!(
            jittered(&w, 8, 0.1, 8, &mut ChaCha8Rng::seed_from_u64(5)),
            w
        );
    }
}
