//! The library entry point: predictions from plain observed tracks equal those that
//! `rankformer predict` (`predict_windows`) makes for the same window, in world coordinates;
//! bad tracks are errors, never panics.

use nn::ParamStore;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rankformer::predict::predict_windows;
use rankformer::predictor::{Observation, PredictError, Predictor};
use rankformer::train::RunConfig;
use rankformer::{Decode, ModelConfig, RankFormer};
use trajdata::scene::SceneConfig;
use trajdata::window::{Window, WindowAgent};

fn config() -> RunConfig {
    let mut c = RunConfig::from_toml("").unwrap();
    c.model = ModelConfig {
        d_model: 16,
        heads: 2,
        ffn: 32,
        neighbours: 3,
        ..ModelConfig::default()
    };
    c
}

fn model(c: &RunConfig) -> (RankFormer, ParamStore<f32>) {
    let mut store = ParamStore::new();
    let m = RankFormer::new(&mut store, &c.model, &mut ChaCha8Rng::seed_from_u64(9));
    (m, store)
}

/// A data window (frames 10 apart) of four walkers: agents 3 and 1 targets, agent 7 seen
/// from the fourth frame only, agent 5 leaving before the last observed frame.
fn window() -> Window {
    let walker = |x0: f64, y0: f64, vx: f64, vy: f64, seen: &dyn Fn(usize) -> bool| {
        (0..20)
            .map(|t| {
                seen(t).then(|| {
                    [
                        x0 + vx * t as f64,
                        y0 + vy * t as f64 + 0.01 * (t * t) as f64,
                    ]
                })
            })
            .collect()
    };
    let agent = |id, target, positions| WindowAgent {
        id,
        positions,
        target,
    };
    Window {
        file: "scene.txt".into(),
        frames: (0..20).map(|t| 100 + 10 * t).collect(),
        agents: vec![
            agent(3, true, walker(0.0, 0.0, 0.5, 0.1, &|_| true)),
            agent(1, true, walker(2.0, 1.0, -0.3, 0.4, &|_| true)),
            agent(7, false, walker(-1.0, 3.0, 0.2, -0.5, &|t| t >= 3)),
            agent(5, false, walker(4.0, -2.0, 0.0, 0.6, &|t| t <= 5)),
        ],
    }
}

/// The window's observed part as tracker rows, in frame order.
fn observations(w: &Window, obs: usize) -> Vec<Observation> {
    let mut rows = Vec::new();
    for t in 0..obs {
        for a in &w.agents {
            if let Some([x, y]) = a.positions[t] {
                rows.push(Observation {
                    agent: a.id,
                    frame: w.frames[t],
                    x,
                    y,
                });
            }
        }
    }
    rows
}

#[test]
fn predictions_from_tracks_equal_those_of_predict_for_the_window() {
    let c = config();
    let (m, store) = model(&c);
    let w = window();
    let scene = SceneConfig::default();
    let reference = predict_windows(&m, &store, std::slice::from_ref(&w), &scene, 1, Decode::All)
        .pop()
        .unwrap();
    let (m2, store2) = model(&c);
    let predictor = Predictor::new(m2, store2, &c);
    let out = predictor.predict(&observations(&w, 8)).unwrap();
    // Agent 5 left before the last observed frame: context, not predicted.
    let ids: Vec<i64> = out.agents.iter().map(|f| f.agent).collect();
    assert_eq!(ids, vec![1, 3, 7]);
    assert!(out.too_short.is_empty());
    for f in &out.agents {
        assert_eq!(f.after_frame, 170);
        let a = reference.ids.iter().position(|&id| id == f.agent).unwrap();
        let o = reference.origins[a];
        let r = &reference.agents[a];
        for (p, q) in f.probs.iter().zip(&r.probs) {
            assert!((p - q).abs() < 1e-5, "agent {}: prob {p} ≠ {q}", f.agent);
        }
        for (mode, rmode) in f.modes.iter().zip(&r.modes) {
            for (p, q) in mode.iter().zip(rmode) {
                let (qx, qy) = (q[0] + o[0], q[1] + o[1]);
                assert!(
                    (p[0] - qx).abs() < 1e-4 && (p[1] - qy).abs() < 1e-4,
                    "agent {}: {p:?} ≠ ({qx}, {qy})",
                    f.agent
                );
            }
        }
        // World coordinates: the first predicted step is near the last observed position.
        let last = w.agents.iter().find(|a| a.id == f.agent).unwrap().positions[7].unwrap();
        let top = &f.modes[f.top()][0];
        assert!((top[0] - last[0]).hypot(top[1] - last[1]) < 5.0);
    }
    // Older history before the window is ignored; rows in any order give the same result.
    let mut shuffled = observations(&w, 8);
    shuffled.reverse();
    shuffled.push(Observation {
        agent: 3,
        frame: 0,
        x: 1e3,
        y: -1e3,
    });
    assert_eq!(predictor.predict(&shuffled).unwrap(), out);
}

#[test]
fn an_agent_seen_once_is_context_and_reported() {
    let c = config();
    let (m, store) = model(&c);
    let predictor = Predictor::new(m, store, &c);
    let mut rows = observations(&window(), 8);
    rows.push(Observation {
        agent: 42,
        frame: 170,
        x: 1.0,
        y: 1.0,
    });
    let out = predictor.predict(&rows).unwrap();
    assert_eq!(out.too_short, vec![42]);
    assert!(out.agents.iter().all(|f| f.agent != 42));
}

#[test]
fn bad_tracks_are_errors_naming_the_observation() {
    let c = config();
    let (m, store) = model(&c);
    let predictor = Predictor::new(m, store, &c);
    let good = observations(&window(), 8);
    let message = |rows: &[Observation]| predictor.predict(rows).unwrap_err().to_string();
    assert!(matches!(predictor.predict(&[]), Err(PredictError::Empty)));
    let mut nan = good.clone();
    nan[4].y = f64::NAN;
    assert!(
        message(&nan).starts_with("observation 4: agent"),
        "{}",
        message(&nan)
    );
    let mut twice = good.clone();
    twice.push(good[0]);
    assert!(
        message(&twice).contains("observed twice in frame 100"),
        "{}",
        message(&twice)
    );
    let mut off = good.clone();
    off.push(Observation {
        agent: 3,
        frame: 165,
        x: 0.0,
        y: 0.0,
    });
    // The smallest gap is now 5, so frame 165 sets the step; with the step fixed at 10 it is
    // off the grid.
    let fixed = {
        let (m, store) = model(&c);
        Predictor::new(m, store, &c).with_frame_step(10)
    };
    let e = fixed.predict(&off).unwrap_err().to_string();
    assert!(
        e.contains("frame 165 is off the grid of frame step 10"),
        "{e}"
    );
    let one: Vec<Observation> = good.iter().filter(|o| o.frame == 170).copied().collect();
    assert!(matches!(
        predictor.predict(&one),
        Err(PredictError::OneFrame)
    ));
    let huge = [
        Observation {
            agent: 1,
            frame: 0,
            x: 0.0,
            y: 0.0,
        },
        Observation {
            agent: 1,
            frame: 1 << 52,
            x: 0.0,
            y: 0.0,
        },
    ];
    // A huge frame step is still a step: two frames of agent 1, one prediction.
    assert_eq!(predictor.predict(&huge).unwrap().agents.len(), 1);
    let beyond = [Observation {
        frame: i64::MAX,
        ..huge[0]
    }];
    assert!(message(&beyond).contains("beyond ±2^53"));
}
