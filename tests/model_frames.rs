//! Heading-aligned agent frames: each agent's own states and future do not depend on how the
//! whole scene is rotated, and predictions come back in the translated local frame.

use proptest::prelude::*;
use rankformer::{AgentFrame, Decode, ModelInput};
use trajdata::batch::batch;
use trajdata::scene::{SceneConfig, scene};
use trajdata::window::{Window, WindowAgent};

/// Three walkers with different headings and curvature; one absent in the first frame.
fn window(speeds: [f64; 3], turn: f64) -> Window {
    let agents = (0..3)
        .map(|a| {
            let dir = a as f64 * 2.1 + 0.3;
            let positions = (0..20)
                .map(|t| {
                    if a == 2 && t == 0 {
                        return None;
                    }
                    let th = dir + turn * t as f64;
                    let r = speeds[a] * 0.4 * t as f64;
                    Some([3.0 * a as f64 + r * th.cos(), -1.0 + r * th.sin()])
                })
                .collect();
            WindowAgent {
                id: a as i64,
                positions,
                target: a != 2,
            }
        })
        .collect();
    Window {
        file: "frames.txt".into(),
        frames: (0..20).map(|f| f * 10).collect(),
        agents,
    }
}

fn input(w: &Window, rotation: f64, frame: AgentFrame) -> ModelInput<f64> {
    let s = scene(w, &SceneConfig::default(), rotation);
    ModelInput::from_batch_decoding(&batch(&[&s], None), Decode::All, frame)
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]

    #[test]
    fn heading_frames_ignore_the_scene_rotation(
        speeds in prop::array::uniform3(0.5f64..2.0),
        turn in -0.05f64..0.05,
        rotation in 0.1f64..6.2,
    ) {
        let w = window(speeds, turn);
        let a = input(&w, 0.0, AgentFrame::Heading);
        let b = input(&w, rotation, AgentFrame::Heading);
        // Positions, velocities, accelerations and heading (f32 inside the batch).
        prop_assert!(max_diff(a.local.data(), b.local.data()) < 1e-3);
        prop_assert!(max_diff(a.future.data(), b.future.data()) < 1e-3);
        // At the last observed frame the velocity points along +x.
        for (m, &slot) in a.real.iter().enumerate() {
            let st = &a.local.data()[(slot * 8 + a.last_obs[m]) * 7..][..7];
            prop_assert!(st[2] > 0.0 && st[3].abs() < 1e-4, "{st:?}");
        }
        // Translated frames do follow the rotation (the test can fail).
        let c = input(&w, 0.0, AgentFrame::Translation);
        let d = input(&w, rotation.max(0.5), AgentFrame::Translation);
        prop_assert!(max_diff(c.future.data(), d.future.data()) > 1e-2);
    }
}

#[test]
fn slow_agents_keep_the_world_axes() {
    let w = window([0.1, 1.0, 0.05], 0.0);
    let x = input(&w, 0.0, AgentFrame::Heading);
    let speeds: Vec<f64> = x
        .real
        .iter()
        .zip(&x.last_obs)
        .map(|(&slot, &t)| {
            let st = &x.local.data()[(slot * 8 + t) * 7..][..7];
            st[2].hypot(st[3])
        })
        .collect();
    for (&slot, &speed) in x.real.iter().zip(&speeds) {
        let expect_turned = speed >= rankformer::MIN_ALIGN_SPEED;
        assert_eq!(x.frame_angle[slot] != 0.0, expect_turned, "speed {speed}");
    }
}

/// A small network of `config` in f64, its parameters drawn from `seed`.
fn build(
    config: &rankformer::ModelConfig,
    seed: u64,
) -> (nn::ParamStore<f64>, rankformer::RankFormer) {
    use rand::SeedableRng;
    let mut store = nn::ParamStore::<f64>::new();
    let model = rankformer::RankFormer::new(
        &mut store,
        config,
        &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed),
    );
    (store, model)
}

/// A small model with 4 decoder neighbour tokens in `frame`, weights from `seed`.
fn small(frame: AgentFrame, seed: u64) -> (nn::ParamStore<f64>, rankformer::RankFormer) {
    build(
        &rankformer::ModelConfig {
            d_model: 16,
            heads: 2,
            ffn: 24,
            bias_hidden: 8,
            k: 3,
            decoder: rankformer::DecoderKind::Modes,
            neighbours: 4,
            agent_frame: frame,
            ..Default::default()
        },
        seed,
    )
}

/// The model's paths and log-probabilities for every agent of `w` turned by `rotation`.
fn outputs(
    (store, model): &(nn::ParamStore<f64>, rankformer::RankFormer),
    w: &Window,
    rotation: f64,
) -> (
    ModelInput<f64>,
    autograd::Tensor<f64>,
    autograd::Tensor<f64>,
) {
    let frame = model.config().agent_frame;
    let s = scene(w, &SceneConfig::default(), rotation);
    let x = ModelInput::<f64>::from_batch_decoding(&batch(&[&s], None), Decode::All, frame);
    let tape = autograd::Tape::no_grad();
    let out = model.forward(&store.bind(&tape, nn::Mode::Eval), &x);
    let (traj, probs) = (out.traj.value().clone(), out.log_probs.value().clone());
    (x, traj, probs)
}

/// A crowd of `n` walkers (more slots than `window`'s three).
fn crowd(n: usize) -> Window {
    let mut w = window([1.0, 1.2, 0.8], 0.02);
    for a in 3..n {
        let positions = (0..20)
            .map(|t| {
                (t >= a % 4).then_some([a as f64 - 0.3 * t as f64, 0.5 * a as f64 + 0.1 * t as f64])
            })
            .collect();
        w.agents.push(WindowAgent {
            id: a as i64,
            positions,
            target: a % 2 == 0,
        });
    }
    w
}

#[test]
fn predictions_do_not_depend_on_the_other_scenes_of_a_batch() {
    use autograd::Tape;
    use nn::Mode;
    let config = rankformer::ModelConfig {
        d_model: 16,
        heads: 2,
        ffn: 24,
        bias_hidden: 8,
        k: 3,
        ..Default::default()
    };
    let (store, model) = build(&config, 3);
    let cfg = SceneConfig::default();
    let a = scene(&window([1.0, 1.5, 0.7], 0.03), &cfg, 0.0);
    let b = scene(&crowd(9), &cfg, 0.0);
    let run = |scenes: &[&trajdata::scene::Scene]| {
        let x = ModelInput::<f64>::from_batch_decoding(
            &batch(scenes, None),
            Decode::All,
            AgentFrame::Translation,
        );
        let tape = Tape::no_grad();
        let out = model.forward(&store.bind(&tape, Mode::Eval), &x);
        (out.traj.value().clone(), out.log_probs.value().clone())
    };
    let (alone_t, alone_p) = run(&[&a]);
    // Scene b pads a to 9 slots and shares every batched op with it.
    let (both_t, both_p) = run(&[&a, &b]);
    let rows = alone_p.shape()[0];
    assert!(both_p.shape()[0] > rows);
    let n_t = alone_t.numel();
    assert!(max_diff(alone_t.data(), &both_t.data()[..n_t]) < 1e-10);
    assert!(max_diff(alone_p.data(), &both_p.data()[..rows * 3]) < 1e-10);
    // Extra agents in the same scene do change agents 0 and 1 (spatial attention): the
    // equality above is not vacuous.
    let (three, _) = run(&[&scene(&crowd(3), &cfg, 0.0)]);
    let (nine, _) = run(&[&scene(&crowd(9), &cfg, 0.0)]);
    let first_two = 2 * 3 * config.pred * 2;
    assert!(max_diff(&three.data()[..first_two], &nine.data()[..first_two]) > 1e-6);
}

/// With heading frames the whole network is rotation-invariant by construction: its own
/// states, the spatial bias `Δs_ij` (turned into `i`'s frame) and the decoder's neighbour
/// tokens are all expressed in each agent's frame, so rotating the scene leaves every
/// predicted path (in the agent's frame) and every mode probability unchanged. World-frame
/// `Δs_ij` (translated frames) do change them: the check can fail.
#[test]
fn heading_frame_models_do_not_see_the_scene_rotation() {
    for (frame, invariant) in [
        (AgentFrame::Heading, true),
        (AgentFrame::Translation, false),
    ] {
        let net = small(frame, 5);
        let run = |rotation: f64| {
            let (_, traj, probs) = outputs(&net, &crowd(7), rotation);
            (traj, probs)
        };
        let (t0, p0) = run(0.0);
        for rotation in [0.7, 2.9, 5.1] {
            let (t1, p1) = run(rotation);
            let change = max_diff(t0.data(), t1.data()).max(max_diff(p0.data(), p1.data()));
            if invariant {
                // The batch holds f32 states: agreement to f32 rounding of the inputs.
                assert!(
                    change < 1e-3,
                    "heading frames, rotation {rotation}: {change}"
                );
            } else {
                assert!(
                    change > 1e-3,
                    "translated frames, rotation {rotation}: {change}"
                );
            }
        }
    }
}

/// The decoder's neighbour tokens: nearest first, and the same neighbours whatever the order
/// of the agents in the file (only their geometry matters).
#[test]
fn neighbour_tokens_do_not_depend_on_the_order_of_agents() {
    use autograd::Tape;
    use nn::Mode;
    let config = rankformer::ModelConfig {
        d_model: 16,
        heads: 2,
        ffn: 24,
        bias_hidden: 8,
        k: 2,
        decoder: rankformer::DecoderKind::Modes,
        neighbours: 3,
        agent_frame: AgentFrame::Heading,
        spatial: false,
        ..Default::default()
    };
    let (store, model) = build(&config, 9);
    let predict = |w: &Window| {
        let s = scene(w, &SceneConfig::default(), 0.0);
        let x = ModelInput::<f64>::from_batch_decoding(
            &batch(&[&s], None),
            Decode::All,
            AgentFrame::Heading,
        );
        let tape = Tape::no_grad();
        let out = model.forward(&store.bind(&tape, Mode::Eval), &x);
        // Per agent id: its K paths.
        let per = out.traj.value().numel() / x.real_agents();
        let mut rows: Vec<(i64, Vec<f64>)> = x
            .real
            .iter()
            .enumerate()
            .map(|(m, &slot)| {
                let id = s.ids[slot];
                (id, out.traj.value().data()[m * per..(m + 1) * per].to_vec())
            })
            .collect();
        rows.sort_by_key(|r| r.0);
        rows
    };
    let w = crowd(8);
    let mut reversed = w.clone();
    reversed.agents.reverse();
    let (a, b) = (predict(&w), predict(&reversed));
    for ((ia, pa), (ib, pb)) in a.iter().zip(&b) {
        assert_eq!(ia, ib);
        assert!(max_diff(pa, pb) < 1e-12, "agent {ia}");
    }
    // Fewer agents around change the paths: the neighbour tokens are read.
    let (c, d) = (predict(&crowd(8)), predict(&crowd(3)));
    assert!(max_diff(&c[0].1, &d[0].1) > 1e-6);
}

/// With speed-scaled heading frames every length the model reads for an agent is in units
/// of its observed speed, so scaling every length of a scene by `c` (people walking `c`
/// times as fast and as far apart) scales every predicted path by `c` and leaves the mode
/// probabilities unchanged. Plain heading frames do not: the check can fail.
#[test]
fn speed_scaled_frames_scale_predictions_with_the_scene() {
    let scaled = |w: &Window, c: f64| {
        let mut w = w.clone();
        for a in &mut w.agents {
            for p in a.positions.iter_mut().flatten() {
                *p = [p[0] * c, p[1] * c];
            }
        }
        w
    };
    for (frame, equivariant) in [
        (AgentFrame::HeadingSpeed, true),
        (AgentFrame::Heading, false),
    ] {
        let net = small(frame, 11);
        let run = |c: f64| {
            let (x, traj, probs) = outputs(&net, &scaled(&crowd(7), c), 0.0);
            // Every agent of the crowd walks faster than the floor at both scales.
            for &slot in &x.real {
                assert!(frame != AgentFrame::HeadingSpeed || x.frame_scale[slot] > 0.6);
            }
            (traj, probs)
        };
        let (t1, p1) = run(1.0);
        for c in [1.7, 2.5] {
            let (tc, pc) = run(c);
            let back: Vec<f64> = tc.data().iter().map(|v| v / c).collect();
            let change = max_diff(t1.data(), &back).max(max_diff(p1.data(), pc.data()));
            if equivariant {
                assert!(change < 1e-3, "speed-scaled frames, scale {c}: {change}");
            } else {
                assert!(change > 1e-3, "heading frames, scale {c}: {change}");
            }
        }
    }
}

#[test]
fn observed_speed_is_the_mean_speed_of_present_frames() {
    let w = window([1.5, 0.9, 0.3], 0.0);
    let x = input(&w, 0.0, AgentFrame::HeadingSpeed);
    // Agents 0 and 1 walk straight at 1.5 and 0.9 m/s; agent 2 at 0.3, below the floor.
    let expect = [1.5, 0.9, rankformer::MIN_SCALE_SPEED];
    for (&slot, want) in x.real.iter().zip(expect) {
        assert!((x.frame_scale[slot] - want).abs() < 1e-4, "slot {slot}");
    }
    // Own positions are in units of that speed: agent 0's frame before the last is one
    // 0.4 s step behind it, along −x.
    let st = &x.local.data()[6 * 7..7 * 7];
    assert!((st[0] + 0.4).abs() < 1e-4, "{st:?}");
}

/// With `speed_residuals` the same weights give each agent's residual to the
/// constant-velocity base times its observed speed `σ_i` (at least 0.5): the prediction is
/// `base + σ_i·r_i` where `r_i + base` is the prediction without it. Both networks.
#[test]
fn speed_residuals_scale_each_residual_by_the_agents_observed_speed() {
    use rankformer::{Architecture, ModelConfig, observed_speed};
    for architecture in [Architecture::Rankformer, Architecture::OwnMlp] {
        let config = |on: bool| ModelConfig {
            d_model: 16,
            heads: 2,
            ffn: 24,
            bias_hidden: 8,
            k: 3,
            neighbours: 2,
            architecture,
            speed_residuals: on,
            ..Default::default()
        };
        let (plain, scaled) = (build(&config(false), 5), build(&config(true), 5));
        // The flag adds no parameter: both stores hold the same weights.
        assert_eq!(plain.0.len(), scaled.0.len());
        let w = crowd(6);
        let (x, t_plain, _) = outputs(&plain, &w, 0.0);
        let (_, t_scaled, _) = outputs(&scaled, &w, 0.0);
        let (k, pred, obs) = (3, 12, x.obs);
        let ld = x.local.data();
        let mut checked_fast = false;
        for (mi, &slot) in x.real.iter().enumerate() {
            let states = &ld[slot * obs * 7..(slot + 1) * obs * 7];
            let sigma = observed_speed(states, &x.obs_mask[slot * obs..(slot + 1) * obs]).max(0.5);
            checked_fast |= sigma > 0.6;
            let last = &ld[(slot * obs + x.last_obs[mi]) * 7..][..7];
            for f in 0..k * pred * 2 {
                let (step, c) = (f / 2 % pred, f % 2);
                let base = last[2 + c] * 0.4 * (step + 1) as f64;
                let at = mi * k * pred * 2 + f;
                let want = base + sigma * (t_plain.data()[at] - base);
                let got = t_scaled.data()[at];
                assert!(
                    (got - want).abs() < 1e-9 * (1.0 + want.abs()),
                    "{architecture:?} agent {mi} value {f}: {got} against {want} (σ {sigma})"
                );
            }
        }
        assert!(checked_fast, "the crowd has an agent faster than the floor");
    }
}

/// `neighbour_dropout` masks neighbour tokens in training passes only: an evaluation pass
/// gives exactly the predictions of the same weights without it, a training pass differs
/// from them, and the same pass seed gives the same masks.
#[test]
fn neighbour_dropout_acts_in_training_passes_only() {
    use rankformer::ModelConfig;
    let config = |rate: f64| ModelConfig {
        d_model: 16,
        heads: 2,
        ffn: 24,
        bias_hidden: 8,
        k: 3,
        neighbours: 4,
        neighbour_dropout: rate,
        ..Default::default()
    };
    let (plain, dropped) = (build(&config(0.0), 5), build(&config(0.5), 5));
    let w = crowd(8);
    let s = scene(&w, &SceneConfig::default(), 0.0);
    let x = ModelInput::<f64>::from_batch_decoding(
        &batch(&[&s], None),
        Decode::All,
        AgentFrame::Heading,
    );
    let run = |(store, model): &(nn::ParamStore<f64>, rankformer::RankFormer), mode| {
        let tape = autograd::Tape::no_grad();
        let out = model.forward(&store.bind(&tape, mode), &x);
        out.traj.value().data().to_vec()
    };
    let eval = run(&plain, nn::Mode::Eval);
    assert_eq!(run(&dropped, nn::Mode::Eval), eval);
    assert_eq!(run(&plain, nn::Mode::Train { seed: 9 }), eval);
    let train = run(&dropped, nn::Mode::Train { seed: 9 });
    assert!(
        max_diff(&train, &eval) > 1e-6,
        "no neighbour token was dropped"
    );
    assert_eq!(run(&dropped, nn::Mode::Train { seed: 9 }), train);
}
