//! Mirror averaging at inference (`model.mirror_average`): the averaged predictions of a
//! reflected window are the reflection of the averaged predictions of the window (exact
//! equivariance, which the plain network has only approximately), and without the switch
//! predictions are unchanged.

use nn::ParamStore;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rankformer::predict::{WindowPrediction, predict_windows};
use rankformer::{Decode, ModelConfig, RankFormer};
use trajdata::scene::SceneConfig;
use trajdata::window::{Window, WindowAgent};

fn config(mirror_average: bool) -> ModelConfig {
    ModelConfig {
        d_model: 16,
        heads: 2,
        ffn: 32,
        neighbours: 3,
        k: 4,
        mirror_average,
        ..ModelConfig::default()
    }
}

/// Three walkers on curved paths, frames 10 apart; `sign` −1 reflects the window (`y → −y`).
fn window(sign: f64) -> Window {
    let walker = |x0: f64, y0: f64, vx: f64, vy: f64, bend: f64| {
        (0..20)
            .map(|t| {
                let t = t as f64;
                Some([x0 + vx * t, sign * (y0 + vy * t + bend * t * t)])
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
        frames: (0..20).map(|t| 10 * t).collect(),
        agents: vec![
            agent(1, true, walker(0.0, 0.3, 0.5, 0.1, 0.01)),
            agent(2, true, walker(2.0, 1.0, -0.3, 0.4, -0.02)),
            agent(3, false, walker(-1.0, 3.0, 0.2, -0.5, 0.0)),
        ],
    }
}

fn predict(config: &ModelConfig, w: &Window) -> WindowPrediction {
    let mut store = ParamStore::new();
    let model = RankFormer::new(&mut store, config, &mut ChaCha8Rng::seed_from_u64(4));
    let scene = SceneConfig {
        obs: config.obs,
        ..SceneConfig::default()
    };
    predict_windows(
        &model,
        &store,
        std::slice::from_ref(w),
        &scene,
        1,
        Decode::All,
    )
    .pop()
    .unwrap()
}

fn distance(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
        .fold(0.0, f64::max)
}

/// The largest distance from a mode of `a` (reflected when `reflect`) to the same-probability
/// mode of `b` matched by nearest path, and the largest probability difference.
fn mismatch(a: &WindowPrediction, b: &WindowPrediction, reflect: bool) -> (f64, f64) {
    let (mut path, mut prob) = (0.0f64, 0.0f64);
    for (pa, pb) in a.agents.iter().zip(&b.agents) {
        for (mode, &p) in pa.modes.iter().zip(&pa.probs) {
            let mode: Vec<[f64; 2]> = if reflect {
                mode.iter().map(|q| [q[0], -q[1]]).collect()
            } else {
                mode.clone()
            };
            let (j, d) = pb
                .modes
                .iter()
                .map(|m| distance(&mode, m))
                .enumerate()
                .min_by(|x, y| x.1.total_cmp(&y.1))
                .unwrap();
            path = path.max(d);
            prob = prob.max((p - pb.probs[j]).abs());
        }
    }
    (path, prob)
}

#[test]
fn averaged_predictions_reflect_with_the_scene() {
    let on = config(true);
    let (direct, reflected) = (predict(&on, &window(1.0)), predict(&on, &window(-1.0)));
    assert_eq!(direct.ids, reflected.ids);
    let (path, prob) = mismatch(&direct, &reflected, true);
    assert!(
        path < 1e-4,
        "averaged paths differ by {path} m after reflection"
    );
    assert!(prob < 1e-5, "averaged probabilities differ by {prob}");
    // The plain network is not equivariant (untrained, it is far from it).
    let off = config(false);
    let (path, _) = mismatch(
        &predict(&off, &window(1.0)),
        &predict(&off, &window(-1.0)),
        true,
    );
    assert!(
        path > 1e-3,
        "the plain network was already equivariant ({path})"
    );
}

#[test]
fn averaging_keeps_each_agent_and_a_probability_distribution() {
    let w = window(1.0);
    let (plain, averaged) = (predict(&config(false), &w), predict(&config(true), &w));
    assert_eq!(plain.ids, averaged.ids);
    assert_eq!(plain.truths, averaged.truths);
    assert_eq!(plain.origins, averaged.origins);
    for a in &averaged.agents {
        assert_eq!(a.modes.len(), 4);
        let total: f64 = a.probs.iter().sum();
        assert!((total - 1.0).abs() < 1e-5, "probabilities sum to {total}");
    }
    // Averaging moved the predictions (the plain network is not equivariant).
    let (path, _) = mismatch(&plain, &averaged, false);
    assert!(path > 1e-4);
}
