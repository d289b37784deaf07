//! Anchored proposals: every mode is its anchor plus a decoded residual, the anchors are the
//! k-means centres of the training futures and stay frozen while training, and under
//! `kmeans_assigned` each target trains the mode of its nearest anchor.

use autograd::{Tape, Tensor};
use nn::{Mode, ParamStore};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rankformer::anchors::{ANCHORS_PARAM, Anchors, base_residuals, kmeans};
use rankformer::train::{RunConfig, RunDir, TrainData, checkpoint::load_model, train};
use rankformer::{
    AgentFrame, Decode, ModelConfig, ModelInput, ModelOutput, RankFormer, ResidualUnit,
    TrajDistance, TrajectoryBase, rankformer_loss,
};
use trajdata::batch::batch;
use trajdata::scene::{SceneConfig, scene};
use trajdata::window::{Window, WindowAgent};

/// A window of `agents` walkers (8 + 12 frames at 0.4 s), each with its own heading, speed
/// and turn, all of them targets; `seed` varies them.
fn window(seed: u64, agents: usize) -> Window {
    let agents = (0..agents)
        .map(|a| {
            let u = (seed * 7 + a as u64 * 13) % 17;
            let (dir, speed, turn) = (
                u as f64 * 0.37,
                0.6 + 0.05 * u as f64,
                0.03 * (u as f64 - 8.0) / 8.0,
            );
            let positions = (0..20)
                .map(|t| {
                    let th = dir + turn * t as f64 * t as f64 / 4.0;
                    let r = speed * 0.4 * t as f64;
                    Some([2.0 * a as f64 + r * th.cos(), r * th.sin()])
                })
                .collect();
            WindowAgent {
                id: a as i64,
                positions,
                target: true,
            }
        })
        .collect();
    Window {
        file: format!("w{seed}.txt"),
        frames: (0..20).map(|f| 10 * (f + seed as i64 * 20)).collect(),
        agents,
    }
}

fn small(anchors: Anchors) -> ModelConfig {
    ModelConfig {
        d_model: 8,
        heads: 2,
        ffn: 12,
        enc_layers: 1,
        dec_layers: 1,
        k: 3,
        bias_hidden: 4,
        neighbours: 2,
        anchors,
        ..ModelConfig::default()
    }
}

fn input(w: &Window) -> ModelInput<f64> {
    let s = scene(w, &SceneConfig::default(), 0.0);
    ModelInput::from_batch_decoding(&batch(&[&s], None), Decode::All, AgentFrame::Heading)
}

fn forward(store: &ParamStore<f64>, model: &RankFormer, x: &ModelInput<f64>) -> ModelOutput<f64> {
    model.forward(&store.bind(&Tape::no_grad(), Mode::Eval), x)
}

/// Distinct anchor values `[K, 2·T_pred]`.
fn some_anchors(k: usize, pred: usize) -> Tensor<f64> {
    Tensor::from_fn(&[k, 2 * pred], |f| 0.25 * f as f64 - 0.1 * (f % 5) as f64)
}

#[test]
fn every_mode_is_its_anchor_plus_the_residual() {
    let cfg = ModelConfig {
        trajectory_base: TrajectoryBase::LastPosition,
        ..small(Anchors::KmeansAssigned)
    };
    let mut store = ParamStore::new();
    let model = RankFormer::new(&mut store, &cfg, &mut ChaCha8Rng::seed_from_u64(1));
    let id = model.anchors().expect("an anchored model has anchors");
    assert_eq!(store.get(id).shape(), &[3, 24]);
    let x = input(&window(0, 4));
    let before = forward(&store, &model, &x);
    let a = some_anchors(3, 12);
    *store.get_mut(id) = a.clone();
    let after = forward(&store, &model, &x);
    let (tb, ta) = (before.traj.value().data(), after.traj.value().data());
    let per_agent = 3 * 24;
    for (f, (b, v)) in tb.iter().zip(ta).enumerate() {
        let expected = a.data()[f % per_agent];
        assert!(
            (v - b - expected).abs() < 1e-12,
            "element {f}: {v} − {b} ≠ {expected}"
        );
    }
    // With the last position as the base, the winner paths are the anchors themselves.
    let w = after
        .winner_paths
        .expect("assigned anchors decide the winners");
    assert_eq!(w.shape(), &[4, 3, 12, 2]);
    for (f, v) in w.data().iter().enumerate() {
        assert_eq!(*v, a.data()[f % per_agent]);
    }
    assert!(before.winner_paths.is_some());
}

#[test]
fn unassigned_anchors_leave_the_winners_to_the_predictions() {
    let mut store = ParamStore::new();
    let model = RankFormer::new(
        &mut store,
        &small(Anchors::Kmeans),
        &mut ChaCha8Rng::seed_from_u64(1),
    );
    let out = forward(&store, &model, &input(&window(0, 3)));
    assert!(out.winner_paths.is_none());
    let mut plain = ParamStore::<f64>::new();
    let none = RankFormer::new(
        &mut plain,
        &small(Anchors::None),
        &mut ChaCha8Rng::seed_from_u64(1),
    );
    assert!(none.anchors().is_none());
    assert!(plain.iter().all(|p| p.name != ANCHORS_PARAM));
}

#[test]
fn assigned_winners_follow_the_anchors_not_the_predictions() {
    let x = input(&window(2, 2));
    let (m, k, pred) = (2, 2, 12);
    let future = x.future.data().to_vec();
    // Mode 0 predicts the future exactly, mode 1 is off by (0.6, 0.8) at every step.
    let traj = Tensor::from_fn(&[m, k, pred, 2], |f| {
        let (mi, kk, rest) = (f / (k * pred * 2), f / (pred * 2) % k, f % (pred * 2));
        let off = if kk == 1 { [0.6, 0.8][rest % 2] } else { 0.0 };
        future[mi * pred * 2 + rest] + off
    });
    // The winner paths say the opposite: mode 1 is the future, mode 0 far away.
    let reference = Tensor::from_fn(&[m, k, pred, 2], |f| {
        let (mi, kk, rest) = (f / (k * pred * 2), f / (pred * 2) % k, f % (pred * 2));
        future[mi * pred * 2 + rest] + if kk == 0 { 50.0 } else { 0.0 }
    });
    let tape = Tape::no_grad();
    let log_probs = Tensor::from_vec([(0.7f64).ln(), (0.3f64).ln()].repeat(m), &[m, k]);
    let output = |winner_paths| ModelOutput {
        traj: tape.leaf(traj.clone()),
        log_probs: tape.leaf(log_probs.clone()),
        winner_paths,
    };
    let wta = rankformer_loss(&output(None), &x, 0.0, 1.0, TrajDistance::L2, None);
    assert!(wta.traj < 1e-2, "the nearest prediction wins: {}", wta.traj);
    assert!((wta.prob + 0.7f64.ln()).abs() < 1e-12);
    let assigned = rankformer_loss(
        &output(Some(reference)),
        &x,
        0.0,
        1.0,
        TrajDistance::L2,
        None,
    );
    assert!(
        (assigned.traj - 1.0).abs() < 1e-6,
        "mode 1 trains: {}",
        assigned.traj
    );
    assert!((assigned.prob + 0.3f64.ln()).abs() < 1e-12);
}

#[test]
fn residuals_are_the_futures_beyond_constant_velocity_and_mirrored() {
    let windows: Vec<Window> = (0..3).map(|s| window(s, 3)).collect();
    let cfg = small(Anchors::Kmeans);
    let scene_cfg = SceneConfig::default();
    let rows = base_residuals(&windows, &scene_cfg, &cfg, false);
    assert_eq!(rows.len(), 9 * 24);
    let mirrored = base_residuals(&windows, &scene_cfg, &cfg, true);
    assert_eq!(mirrored.len(), 2 * rows.len());
    for (r, pair) in rows.chunks(24).zip(mirrored.chunks(48)) {
        let (flip, same) = pair.split_at(24);
        assert_eq!(same, r);
        for (j, (f, v)) in flip.iter().zip(r).enumerate() {
            assert_eq!(*f, if j % 2 == 1 { -v } else { *v });
        }
    }
    // A walker going straight at constant speed has no residual in its heading frame.
    let straight = Window {
        agents: vec![WindowAgent {
            id: 0,
            positions: (0..20)
                .map(|t| Some([1.0 + 0.5 * t as f64, 2.0 - 0.3 * t as f64]))
                .collect(),
            target: true,
        }],
        ..window(0, 1)
    };
    let r = base_residuals(&[straight], &scene_cfg, &cfg, false);
    // (Scenes hold f32 positions.)
    assert!(r.iter().all(|v| v.abs() < 1e-5), "{r:?}");
}

/// A walker seen at constant velocity `(speed, 0)` m/s for the 8 observed frames who then
/// drifts sideways, `side` metres a frame, over the 12 predicted ones.
fn drifting(id: i64, y: f64, speed: f64, side: f64) -> WindowAgent {
    WindowAgent {
        id,
        positions: (0..20)
            .map(|t| {
                let lateral = side * (t as f64 - 7.0).max(0.0);
                Some([speed * 0.4 * t as f64, y + lateral])
            })
            .collect(),
        target: true,
    }
}

/// Two drifting walkers, 1.2 m/s and 0.3 m/s (whose unit is the floor, 0.5 m/s).
fn two_speeds() -> (Window, [f64; 2]) {
    let w = Window {
        agents: vec![drifting(0, 0.0, 1.2, 0.05), drifting(1, 3.0, 0.3, -0.04)],
        ..window(0, 1)
    };
    (w, [1.2, 0.5])
}

/// `w`'s k-means rows under `cfg` with the anchors in metres (`speed_anchors` off).
fn metre_residuals(w: &Window, cfg: &ModelConfig) -> Vec<f64> {
    let metric = ModelConfig {
        speed_anchors: false,
        ..cfg.clone()
    };
    base_residuals(
        std::slice::from_ref(w),
        &SceneConfig::default(),
        &metric,
        false,
    )
}

#[test]
fn speed_anchors_are_in_units_of_each_agents_speed() {
    let cfg = ModelConfig {
        trajectory_base: TrajectoryBase::LastPosition,
        speed_residuals: true,
        speed_anchors: true,
        ..small(Anchors::KmeansAssigned)
    };
    assert_eq!(cfg.validate(), Ok(()));
    let mut store = ParamStore::new();
    let model = RankFormer::new(&mut store, &cfg, &mut ChaCha8Rng::seed_from_u64(1));
    let id = model.anchors().unwrap();
    let (w, units) = two_speeds();
    let x = input(&w);
    let before = forward(&store, &model, &x);
    let a = some_anchors(3, 12);
    *store.get_mut(id) = a.clone();
    let after = forward(&store, &model, &x);
    let (tb, ta) = (before.traj.value().data(), after.traj.value().data());
    let per_agent = 3 * 24;
    let winners = after
        .winner_paths
        .expect("assigned anchors decide the winners");
    for (f, (b, v)) in tb.iter().zip(ta).enumerate() {
        let expected = a.data()[f % per_agent] * units[f / per_agent];
        assert!(
            (v - b - expected).abs() < 1e-4,
            "element {f}: {v} − {b} ≠ {expected}"
        );
        // With the last position as the base, the winner paths are the scaled anchors.
        assert!((winners.data()[f] - expected).abs() < 1e-4, "winner {f}");
    }

    // The k-means rows are the metre residuals divided by the same units.
    let metres = metre_residuals(&w, &cfg);
    let speed = base_residuals(&[w], &SceneConfig::default(), &cfg, false);
    assert_eq!(metres.len(), 2 * 24);
    assert!(metres.iter().any(|v| v.abs() > 0.1), "the walkers drift");
    for (j, (m, s)) in metres.iter().zip(&speed).enumerate() {
        let unit = units[j / 24];
        assert!(
            (s * unit - m).abs() < 1e-4,
            "row value {j}: {s} × {unit} ≠ {m}"
        );
    }
}

#[test]
fn training_sets_the_anchors_from_the_data_and_keeps_them_frozen() {
    let train_windows: Vec<Window> = (0..12).map(|s| window(s, 3)).collect();
    let val: Vec<Window> = (12..14).map(|s| window(s, 3)).collect();
    let scene_cfg = SceneConfig::default();
    let mut config = RunConfig::from_toml("").unwrap();
    config.model = small(Anchors::KmeansAssigned);
    config.train.epochs = 2;
    config.train.batch_scenes = 4;
    config.train.seed = 5;
    config.train.mirror = true;
    let dir = std::env::temp_dir().join(format!("anchored-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = TrainData {
        train: train_windows.clone(),
        train_reversed: Vec::new(),
        train_paced: Vec::new(),
        val,
        scene: scene_cfg,
    };
    train(&config, &data, &RunDir::new(&dir), false, &mut |_| {}).expect("trains");
    let rows = base_residuals(&train_windows, &scene_cfg, &config.model, true);
    let expected = kmeans(&rows, 24, 3, 5).unwrap();
    for file in ["best.safetensors", "last.safetensors"] {
        let loaded = load_model(&dir.join(file)).expect("loads");
        let id = loaded.model.anchors().unwrap();
        let got = loaded.store.get(id).data();
        assert!(
            expected.iter().any(|v| v.abs() > 1e-3),
            "the anchors are not all zero"
        );
        for (g, e) in got.iter().zip(&expected) {
            assert_eq!(
                *g, *e as f32,
                "{file}: the anchors moved or are not the k-means centres"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Under `residual_unit = "base_speed"` the unit is the constant-velocity base's speed (the
/// last observed step's), not the mean observed speed: for a walker speeding up over the
/// observed frames the two differ.
#[test]
fn base_speed_units_are_the_last_observed_steps_speed() {
    let speeding = WindowAgent {
        id: 0,
        positions: (0..20)
            .map(|t| {
                let t = t as f64;
                let along = if t <= 7.0 {
                    0.1 * t * t
                } else {
                    4.9 + 1.3 * (t - 7.0)
                };
                Some([along, 0.05 * (t - 7.0).max(0.0)])
            })
            .collect(),
        target: true,
    };
    let w = Window {
        agents: vec![speeding, drifting(1, 3.0, 0.3, -0.04)],
        ..window(0, 1)
    };
    let base = ModelConfig {
        speed_residuals: true,
        speed_anchors: true,
        ..small(Anchors::Kmeans)
    };
    let unit = |residual_unit| {
        let cfg = ModelConfig {
            residual_unit,
            ..base.clone()
        };
        base_residuals(
            std::slice::from_ref(&w),
            &SceneConfig::default(),
            &cfg,
            false,
        )
    };
    let metres = metre_residuals(&w, &base);
    let (last, mean) = (unit(ResidualUnit::BaseSpeed), unit(ResidualUnit::MeanSpeed));
    // The last observed step: 0.1·(49 − 36) m in 0.4 s; the slow walker at the 0.5 floor.
    let last_speed = 0.1 * 13.0 / 0.4;
    for (j, (m, l)) in metres.iter().zip(&last).enumerate() {
        let u = if j < 24 { last_speed } else { 0.5 };
        assert!((l * u - m).abs() < 1e-4, "value {j}: {l} × {u} ≠ {m}");
    }
    let ratio = metres[23] / mean[23];
    assert!(
        (ratio - last_speed).abs() > 0.5,
        "the mean observed speed {ratio} is not the last step's"
    );
}
