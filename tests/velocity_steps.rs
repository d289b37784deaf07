//! `model.velocity_steps`: the heading an agent's frame turns to and the velocity its
//! constant-velocity base extrapolates are the mean of its last `n` observed steps, a
//! backward difference `(x_T − x_{T−n}) / (n·dt)` of observed positions only.

use proptest::prelude::*;
use rankformer::{
    AgentFrame, Architecture, Decode, ModelConfig, ModelInput, RankFormer, observed_velocity,
};
use trajdata::batch::batch;
use trajdata::scene::{SceneConfig, scene};
use trajdata::window::{Window, WindowAgent};

const DT: f64 = 0.4;

/// One window of `paths` (20 frames each, `None` where an agent is absent), all targets.
fn window(paths: Vec<Vec<Option<[f64; 2]>>>) -> Window {
    Window {
        file: "steps.txt".into(),
        frames: (0..20).map(|f| f * 10).collect(),
        agents: paths
            .into_iter()
            .enumerate()
            .map(|(a, positions)| WindowAgent {
                id: a as i64,
                positions,
                target: true,
            })
            .collect(),
    }
}

/// A walker from `(1, y0)` along heading `dir` whose step lengths alternate between `short`
/// and `long` and who sways sideways by `sway` every other frame.
fn zigzag(y0: f64, dir: f64, short: f64, long: f64, sway: f64) -> Vec<Option<[f64; 2]>> {
    let (c, s) = (dir.cos(), dir.sin());
    let mut along = 0.0;
    (0..20)
        .map(|t| {
            if t > 0 {
                along += if t % 2 == 0 { long } else { short };
            }
            let side = if t % 2 == 0 { 0.0 } else { sway };
            Some([1.0 + along * c - side * s, y0 + along * s + side * c])
        })
        .collect()
}

fn input(w: &Window, steps: usize) -> ModelInput<f64> {
    let s = scene(w, &SceneConfig::default(), 0.0);
    ModelInput::from_batch_with(&batch(&[&s], None), Decode::All, AgentFrame::Heading, steps)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]

    /// The frame's heading is that of `x_T − x_{T−n}`, and the base velocity is that
    /// displacement over `n·dt`, turned into the frame.
    #[test]
    fn the_heading_and_the_base_are_the_n_step_backward_difference(
        dir in -3.1f64..3.1,
        short in 0.1f64..0.6,
        long in 0.3f64..1.0,
        sway in -0.2f64..0.2,
        steps in 1usize..8,
    ) {
        let path = zigzag(-2.0, dir, short, long, sway);
        let x = input(&window(vec![path.clone()]), steps);
        let (last, from) = (path[7].unwrap(), path[7 - steps].unwrap());
        let d = [(last[0] - from[0]) / (steps as f64 * DT), (last[1] - from[1]) / (steps as f64 * DT)];
        let angle = d[1].atan2(d[0]);
        let slot = x.real[0];
        let turn = x.frame_angle[slot] - angle;
        prop_assert!(turn.sin().abs() < 1e-5 && turn.cos() > 0.0, "{} against {angle}", x.frame_angle[slot]);
        let v = &x.base_velocity.data()[..2];
        // In the agent's own frame the n-step velocity points along +x.
        prop_assert!((v[0] - d[0].hypot(d[1])).abs() < 1e-5 && v[1].abs() < 1e-5, "{v:?} against {d:?}");
    }
}

/// One step is the default: the inputs are exactly those of `from_batch_decoding`, the base
/// velocity that of the last observed frame.
#[test]
fn one_step_is_the_last_observed_velocity() {
    let w = window(vec![
        zigzag(-2.0, 0.7, 0.2, 0.7, 0.1),
        zigzag(3.0, -2.0, 0.5, 0.3, -0.15),
    ]);
    let s = scene(&w, &SceneConfig::default(), 0.0);
    let b = batch(&[&s], None);
    let plain = ModelInput::<f64>::from_batch_decoding(&b, Decode::All, AgentFrame::Heading);
    let one = ModelInput::<f64>::from_batch_with(&b, Decode::All, AgentFrame::Heading, 1);
    assert_eq!(plain.frame_angle, one.frame_angle);
    assert_eq!(plain.local.data(), one.local.data());
    assert_eq!(plain.base_velocity.data(), one.base_velocity.data());
    let (obs, ld) = (plain.obs, plain.local.data());
    for (mi, &slot) in plain.real.iter().enumerate() {
        let st = &ld[(slot * obs + plain.last_obs[mi]) * 7..][..7];
        assert_eq!(&plain.base_velocity.data()[mi * 2..mi * 2 + 2], &st[2..4]);
    }
    // More steps turn the swaying walkers' frames differently.
    let three = ModelInput::<f64>::from_batch_with(&b, Decode::All, AgentFrame::Heading, 3);
    assert_ne!(plain.frame_angle, three.frame_angle);
}

/// An agent seen for fewer frames than `n` steps averages the differences it has; the
/// first frame it is seen in (whose velocity repeats its first step) is not counted twice.
#[test]
fn an_agent_seen_briefly_averages_the_steps_it_has() {
    // `[T, 7]` states of an agent seen in frames 5, 6 and 7: velocities 1 (frame 5, a copy
    // of its first step), 1 and 3 along x, −0.5 along y at frame 7.
    let mut states = vec![0.0f32; 8 * 7];
    for (t, v) in [(5, [1.0, 0.0]), (6, [1.0, 0.0]), (7, [3.0, -0.5])] {
        states[t * 7 + 2] = v[0];
        states[t * 7 + 3] = v[1];
    }
    let present: Vec<bool> = (0..8).map(|t| t >= 5).collect();
    assert_eq!(observed_velocity(&states, &present, 7, 5), [2.0, -0.25]);
    assert_eq!(observed_velocity(&states, &present, 7, 2), [2.0, -0.25]);
    assert_eq!(observed_velocity(&states, &present, 7, 1), [3.0, -0.5]);
    // With no difference at all (seen in the last frame only) the last velocity stands.
    let lone: Vec<bool> = (0..8).map(|t| t == 7).collect();
    assert_eq!(observed_velocity(&states, &lone, 7, 4), [3.0, -0.5]);
}

/// The model's paths sit on the n-step base: for walkers along the world's x axis (every `n`
/// gives the same heading, so the network reads the same inputs) the paths of two settings
/// differ by their two bases alone.
#[test]
fn the_paths_move_with_the_base_velocity() {
    let w = window(vec![
        zigzag(-2.0, 0.0, 0.2, 0.7, 0.0),
        zigzag(1.0, 0.0, 0.6, 0.3, 0.0),
        zigzag(4.0, 0.0, 0.35, 0.5, 0.0),
    ]);
    let s = scene(&w, &SceneConfig::default(), 0.0);
    let b = batch(&[&s], None);
    for architecture in [Architecture::Rankformer, Architecture::OwnMlp] {
        let paths = |steps: usize| {
            use rand::SeedableRng;
            let cfg = ModelConfig {
                d_model: 16,
                heads: 2,
                ffn: 24,
                bias_hidden: 8,
                k: 3,
                neighbours: 2,
                architecture,
                speed_residuals: true,
                velocity_steps: steps,
                ..Default::default()
            };
            let mut store = nn::ParamStore::<f64>::new();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let model = RankFormer::new(&mut store, &cfg, &mut rng);
            let x = ModelInput::<f64>::for_model(&b, Decode::All, &cfg);
            let tape = autograd::Tape::no_grad();
            let out = model.forward(&store.bind(&tape, nn::Mode::Eval), &x);
            (x, out.traj.value().clone())
        };
        let ((x1, t1), (x4, t4)) = (paths(1), paths(4));
        assert_eq!(
            x1.local.data(),
            x4.local.data(),
            "the network reads the same states"
        );
        let (k, pred) = (3, 12);
        let mut moved = 0.0f64;
        for mi in 0..x1.real_agents() {
            let (v1, v4) = (x1.base_velocity.data(), x4.base_velocity.data());
            for f in 0..k * pred * 2 {
                let (step, c) = (f / 2 % pred, f % 2);
                let shift = (v4[mi * 2 + c] - v1[mi * 2 + c]) * DT * (step + 1) as f64;
                let at = mi * k * pred * 2 + f;
                let got = t4.data()[at] - t1.data()[at];
                assert!(
                    (got - shift).abs() < 1e-9,
                    "{architecture:?} agent {mi} value {f}: {got} against {shift}"
                );
                moved = moved.max(shift.abs());
            }
        }
        assert!(moved > 0.1, "the two bases differ ({moved})");
    }
}

/// The setting is checked against the observed frames, naming the field.
#[test]
fn impossible_step_counts_are_refused_by_name() {
    for steps in [0, 8, 100] {
        let err = ModelConfig {
            velocity_steps: steps,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(err.starts_with("model.velocity_steps:"), "{err}");
    }
    for steps in [1, 3, 7] {
        let ok = ModelConfig {
            velocity_steps: steps,
            ..Default::default()
        };
        assert_eq!(ok.validate(), Ok(()));
    }
}
