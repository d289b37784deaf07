//! The whole RankFormer loss, gradient-checked in f64 against a sample of the parameters of
//! every block on a tiny configuration, plus shape and ablation checks.

use autograd::gradcheck::GradCheckConfig;
use autograd::{Tape, Var};
use nn::{Binding, Mode, ParamStore};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rankformer::{ModelConfig, ModelInput, RankFormer, rankformer_loss};
use trajdata::batch::batch;
use trajdata::scene::{SceneConfig, scene};
use trajdata::window::{Window, WindowAgent};

fn tiny(spatial: bool) -> ModelConfig {
    ModelConfig {
        d_model: 8,
        heads: 2,
        ffn: 12,
        enc_layers: 1,
        dec_layers: 1,
        k: 3,
        bias_hidden: 4,
        obs: 3,
        pred: 2,
        spatial,
        // The decoder's neighbour tokens are an inter-agent path: on with `spatial`.
        neighbours: if spatial { 2 } else { 0 },
        ..ModelConfig::default()
    }
}

/// Two scenes: 3 and 2 agents (one context agent seen once, so padding and masks are used).
fn input() -> ModelInput<f64> {
    input_in(rankformer::AgentFrame::Translation)
}

/// [`input`]'s two scenes, each agent's states in `frame`.
fn input_in(frame: rankformer::AgentFrame) -> ModelInput<f64> {
    input_of(frame, false)
}

/// [`input`]'s two scenes, agent 5 a training target whose future is cut short (it leaves
/// after the first predicted frame, `trajdata::partial`).
fn input_with_a_partial_target() -> ModelInput<f64> {
    input_of(rankformer::AgentFrame::Translation, true)
}

fn input_of(frame: rankformer::AgentFrame, cut_short: bool) -> ModelInput<f64> {
    let track = |x0: f64,
                 y0: f64,
                 vx: f64,
                 vy: f64,
                 present: &dyn Fn(usize) -> bool|
     -> Vec<Option<[f64; 2]>> {
        (0..5)
            .map(|t| {
                present(t).then(|| {
                    [
                        x0 + vx * t as f64 + 0.05 * (t * t) as f64,
                        y0 + vy * t as f64,
                    ]
                })
            })
            .collect()
    };
    let all = |_: usize| true;
    let w1 = Window {
        file: "a.txt".into(),
        frames: (0..5).collect(),
        agents: vec![
            WindowAgent {
                id: 1,
                positions: track(0.0, 0.0, 0.4, 0.1, &all),
                target: true,
            },
            WindowAgent {
                id: 2,
                positions: track(1.0, 2.0, -0.3, 0.2, &all),
                target: true,
            },
            WindowAgent {
                id: 3,
                positions: track(2.0, -1.0, 0.1, 0.3, &|t| t == 1),
                target: false,
            },
        ],
    };
    let w2 = Window {
        file: "b.txt".into(),
        frames: (0..5).collect(),
        agents: vec![
            WindowAgent {
                id: 4,
                positions: track(-1.0, 0.5, 0.2, -0.2, &all),
                target: true,
            },
            WindowAgent {
                id: 5,
                positions: track(0.5, 0.5, 0.0, 0.35, &|t| !cut_short || t < 4),
                target: true,
            },
        ],
    };
    let cfg = SceneConfig {
        obs: 3,
        dt: 0.4,
        ..Default::default()
    };
    let (a, b) = (scene(&w1, &cfg, 0.0), scene(&w2, &cfg, 0.0));
    ModelInput::from_batch_decoding(&batch(&[&a, &b], None), rankformer::Decode::All, frame)
}

fn model(spatial: bool) -> (ParamStore<f64>, RankFormer) {
    model_of(&tiny(spatial))
}

fn model_of(config: &ModelConfig) -> (ParamStore<f64>, RankFormer) {
    let mut store = ParamStore::new();
    let model = RankFormer::new(&mut store, config, &mut ChaCha8Rng::seed_from_u64(3));
    (store, model)
}

/// The default tiny model's outputs on [`input`] (evaluation mode, nothing recorded for a
/// gradient), and that input.
fn tiny_outputs() -> (rankformer::ModelOutput<f64>, ModelInput<f64>) {
    let (store, model) = model_of(&tiny(true));
    let x = input();
    let tape = Tape::no_grad();
    let out = model.forward(&store.bind(&tape, Mode::Eval), &x);
    (out, x)
}

/// `√(‖Ŷ_ims − Y_is‖² + 10⁻⁶)`: the L2 distance `rankformer_loss` measures between mode `m`
/// of agent `i` and its future at step `s`, recomputed from the outputs.
fn step_l2(
    out: &rankformer::ModelOutput<f64>,
    x: &ModelInput<f64>,
    i: usize,
    m: usize,
    s: usize,
) -> f64 {
    let (k, pred) = (out.traj.shape()[1], out.traj.shape()[2]);
    let at = |c: usize| {
        out.traj.value().data()[((i * k + m) * pred + s) * 2 + c]
            - x.future.data()[(i * pred + s) * 2 + c]
    };
    (at(0).powi(2) + at(1).powi(2) + 1e-6).sqrt()
}

#[test]
fn outputs_have_the_promised_shapes_and_distributions() {
    for spatial in [true, false] {
        let (store, model) = model(spatial);
        let x = input();
        let tape = Tape::no_grad();
        let out = model.forward(&store.bind(&tape, Mode::Eval), &x);
        assert_eq!(x.real_agents(), 5);
        assert_eq!(out.traj.shape(), &[5, 3, 2, 2]);
        assert_eq!(out.log_probs.shape(), &[5, 3]);
        assert!(out.traj.value().all_finite());
        for row in out.log_probs.value().data().chunks(3) {
            let total: f64 = row.iter().map(|l| l.exp()).sum();
            assert!((total - 1.0).abs() < 1e-12);
        }
        let names: Vec<_> = store.iter().map(|p| p.name.clone()).collect();
        assert_eq!(
            names
                .iter()
                .any(|n| n.starts_with("encoder.layers.0.spatial.")),
            spatial
        );
        assert!(names.iter().any(|n| n == "decoder.intent"));
        assert!(names.iter().any(|n| n.starts_with("ranker.modal_bias.")));
    }
}

#[test]
fn spatial_attention_lets_neighbours_change_predictions() {
    // Moving a context agent changes the targets' predictions only with spatial attention on.
    for spatial in [true, false] {
        let (store, model) = model(spatial);
        let x = input();
        let mut y = input();
        let slot = y.real[2] * 3 + 1; // the context agent's one observed frame
        y.world.data_mut()[slot * 7] += 3.0;
        let run = |i: &ModelInput<f64>| {
            model
                .forward(&store.bind(&Tape::no_grad(), Mode::Eval), i)
                .traj
                .value()
                .clone()
        };
        let (a, b) = (run(&x), run(&y));
        let first_target_differs = a.data()[..12]
            .iter()
            .zip(&b.data()[..12])
            .any(|(p, q)| (p - q).abs() > 1e-12);
        assert_eq!(first_target_differs, spatial, "spatial = {spatial}");
    }
}

mod gradcheck {
    use super::*;

    fn check(spatial: bool) {
        check_config(&tiny(spatial));
    }

    fn check_config(config: &ModelConfig) {
        check_with(config, rankformer::TrajDistance::Mse.into());
    }

    fn check_with(config: &ModelConfig, distance: rankformer::DistanceSpec) {
        check_mixed(config, distance, 0.2.into());
    }

    fn check_mixed(
        config: &ModelConfig,
        distance: rankformer::DistanceSpec,
        mixing: rankformer::Mixing,
    ) {
        check_full(config, distance, mixing, None);
    }

    /// The whole loss, plus `w·L_div` when `diversity` is `Some((w, σ))`.
    fn check_full(
        config: &ModelConfig,
        distance: rankformer::DistanceSpec,
        mixing: rankformer::Mixing,
        diversity: Option<(f64, f64)>,
    ) {
        let x = if config.agent_frame == rankformer::AgentFrame::HeadingSpeed {
            input_in(config.agent_frame)
        } else {
            input()
        };
        check_on(config, distance, mixing, diversity, x, 0.0);
    }

    /// [`check_full`] on the input `x`, each target weighted under `train.window_balance =
    /// balance`.
    fn check_on(
        config: &ModelConfig,
        distance: rankformer::DistanceSpec,
        mixing: rankformer::Mixing,
        diversity: Option<(f64, f64)>,
        x: ModelInput<f64>,
        balance: f64,
    ) {
        let (mut store, model) = model_of(config);
        // Biases start at zero, and zero-valued inputs (padding, the last observed position,
        // e_k − e_k) would then put ReLUs exactly on their kink, where finite differences are
        // meaningless. Move every bias off zero; the check is about the gradient rules.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for p in store.iter_mut().filter(|p| p.name.ends_with(".bias")) {
            let n = p.value.numel();
            let shape = p.value.shape().to_vec();
            p.value = autograd::Tensor::from_vec(
                (0..n)
                    .map(|_| {
                        let m: f64 = rand::RngExt::random_range(&mut rng, 0.05..0.3);
                        if rand::RngExt::random::<bool>(&mut rng) {
                            m
                        } else {
                            -m
                        }
                    })
                    .collect(),
                &shape,
            );
        }
        // Anchors apart, so that no two modes tie for a target's nearest anchor.
        for p in store
            .iter_mut()
            .filter(|p| p.name == rankformer::anchors::ANCHORS_PARAM)
        {
            let n = p.value.numel();
            let shape = p.value.shape().to_vec();
            p.value = autograd::Tensor::from_vec(
                (0..n)
                    .map(|i| 0.3 * i as f64 - 0.1 * (i * i % 7) as f64)
                    .collect(),
                &shape,
            );
        }
        let config = GradCheckConfig {
            max_elements_per_input: Some(3),
            ..Default::default()
        };
        let values = store.values();
        autograd::gradcheck::check_gradients(
            |v: &[Var<f64>]| {
                let p = Binding::from_vars(v[0].tape(), v.to_vec(), Mode::Eval);
                let out = model.forward(&p, &x);
                let loss = rankformer::rankformer_loss_balanced(
                    &out, &x, mixing, 1.0, distance, None, balance,
                )
                .total;
                match diversity {
                    None => loss,
                    Some((w, sigma)) => loss
                        .add(&rankformer::diversity::diversity_term(&out, &x, sigma).mul_scalar(w)),
                }
            },
            &values,
            &config,
        )
        .unwrap_or_else(|e| {
            let name = match &e {
                autograd::gradcheck::GradCheckError::Mismatch { worst, .. } => {
                    store.iter().nth(worst.input).unwrap().name.clone()
                }
                _ => String::new(),
            };
            panic!("{e} (parameter {name})")
        });
    }

    #[test]
    fn whole_loss_with_spatial_attention() {
        check(true);
    }

    #[test]
    fn whole_loss_without_spatial_attention() {
        check(false);
    }

    /// The paper's decoder (`K·T_pred` step tokens, world axes, no neighbour tokens).
    #[test]
    fn whole_loss_of_the_papers_model() {
        check_config(&ModelConfig {
            decoder: rankformer::DecoderKind::Steps,
            agent_frame: rankformer::AgentFrame::Translation,
            neighbours: 0,
            ..tiny(true)
        });
    }

    /// Speed-scaled heading frames (every length in units of the agent's speed, the paths
    /// scaled back) with the decoder's queries made from the whole observed history.
    #[test]
    fn whole_loss_in_speed_scaled_frames_with_history_queries() {
        check_config(&ModelConfig {
            agent_frame: rankformer::AgentFrame::HeadingSpeed,
            decoder_query: rankformer::DecoderQuery::History,
            neighbours: 2,
            ..tiny(true)
        });
    }

    /// Residuals in units of each agent's observed speed (`model.speed_residuals`).
    #[test]
    fn whole_loss_with_speed_residuals() {
        check_config(&ModelConfig {
            speed_residuals: true,
            neighbours: 2,
            ..tiny(true)
        });
    }

    /// An output layer per mode in the decoder head (`model.mode_heads`), with speed
    /// residuals (the K=20 model's).
    #[test]
    fn whole_loss_with_per_mode_heads() {
        check_config(&ModelConfig {
            mode_heads: true,
            speed_residuals: true,
            ..tiny(true)
        });
    }

    /// Each mode's residual in the smooth basis (`model.residual_basis`; one vector for the
    /// two predicted frames of the tiny model), with the K=20 model's per-mode heads and
    /// speed residuals.
    #[test]
    fn whole_loss_with_a_residual_basis() {
        check_config(&ModelConfig {
            residual_basis: 1,
            mode_heads: true,
            speed_residuals: true,
            ..tiny(true)
        });
    }

    /// The own-states MLP with its residuals in the smooth basis (as many vectors as frames).
    #[test]
    fn whole_loss_of_the_own_states_mlp_with_a_residual_basis() {
        check_config(&ModelConfig {
            architecture: rankformer::Architecture::OwnMlp,
            residual_basis: 2,
            ..tiny(false)
        });
    }

    /// The learned baseline over the agent's own states.
    #[test]
    fn whole_loss_of_the_own_states_mlp() {
        check_config(&ModelConfig {
            architecture: rankformer::Architecture::OwnMlp,
            ..tiny(false)
        });
    }

    /// The L2 distance with an endpoint term (`d_ik = ADE + w·FDE`), on the default model.
    #[test]
    fn whole_loss_with_the_l2_distance_and_an_endpoint_term() {
        check_with(
            &tiny(true),
            rankformer::DistanceSpec {
                kind: rankformer::TrajDistance::L2,
                endpoint_weight: 0.7,
            },
        );
    }

    /// A target whose future is cut short: its present steps averaged, its endpoint term at
    /// its last present step.
    #[test]
    fn whole_loss_with_a_partial_target() {
        check_on(
            &tiny(true),
            rankformer::DistanceSpec {
                kind: rankformer::TrajDistance::L2,
                endpoint_weight: 0.7,
            },
            0.2.into(),
            None,
            input_with_a_partial_target(),
            0.0,
        );
    }

    /// Targets weighted by their window's target count (`train.window_balance`): the two
    /// scenes' targets weigh differently.
    #[test]
    fn whole_loss_with_window_balance() {
        let mut x = input();
        // Scene 0's second walker only as context: one target there, two in scene 1.
        x.target[1] = false;
        let per_scene: Vec<usize> = (0..x.scenes)
            .map(|s| {
                (0..x.real_agents())
                    .filter(|&mi| x.target[mi] && x.real[mi] / x.agents == s)
                    .count()
            })
            .collect();
        assert!(
            per_scene[0] != per_scene[1],
            "the scenes' target counts differ: {per_scene:?}"
        );
        check_on(
            &tiny(true),
            rankformer::TrajDistance::L2.into(),
            0.2.into(),
            None,
            x,
            0.7,
        );
    }

    /// The top-1 term: the ranker's most probable mode trained on every target as well.
    /// The diversity term at its default σ, where the tiny model's modes feel it (`L_div`
    /// is about 0.7 there at initialisation, far from both 0 and 1).
    #[test]
    fn whole_loss_with_the_diversity_term() {
        check_full(
            &tiny(true),
            rankformer::TrajDistance::L2.into(),
            0.2.into(),
            Some((0.7, 4.0)),
        );
    }

    #[test]
    fn whole_loss_with_the_top1_term() {
        check_mixed(
            &tiny(true),
            rankformer::TrajDistance::L2.into(),
            rankformer::Mixing {
                eps: 0.2,
                nearest: None,
                top1_weight: 0.6,
            },
        );
    }

    /// Evolving winner-takes-all: the two modes nearest each target share `L_traj` (K = 3,
    /// `round(3^0.63) = 2`), the ranker's target the ε-greedy winner.
    #[test]
    fn whole_loss_with_the_nearest_modes_sharing_l_traj() {
        check_mixed(
            &tiny(true),
            rankformer::TrajDistance::L2.into(),
            rankformer::Mixing {
                eps: 0.2,
                nearest: Some(0.63),
                top1_weight: 0.0,
            },
        );
    }

    /// Modes anchored to fixed prototypes, each target training the mode of its nearest
    /// anchor (the anchors get the loss's gradient, though training keeps them frozen).
    #[test]
    fn whole_loss_with_assigned_anchors() {
        for architecture in [
            rankformer::Architecture::Rankformer,
            rankformer::Architecture::OwnMlp,
        ] {
            check_config(&ModelConfig {
                anchors: rankformer::anchors::Anchors::KmeansAssigned,
                agent_frame: rankformer::AgentFrame::Heading,
                architecture,
                ..tiny(true)
            });
        }
    }

    /// Anchors in units of each agent's speed (`model.speed_anchors`): mode `k` is the base
    /// plus `σ_i·(a_k + r_ik)`, `σ_i` its mean observed speed or its base's
    /// (`model.residual_unit`).
    #[test]
    fn whole_loss_with_speed_anchors() {
        for (anchors, residual_unit) in [
            (
                rankformer::anchors::Anchors::Kmeans,
                rankformer::ResidualUnit::MeanSpeed,
            ),
            (
                rankformer::anchors::Anchors::KmeansAssigned,
                rankformer::ResidualUnit::BaseSpeed,
            ),
        ] {
            check_config(&ModelConfig {
                anchors,
                residual_unit,
                speed_anchors: true,
                speed_residuals: true,
                agent_frame: rankformer::AgentFrame::Heading,
                ..tiny(true)
            });
        }
    }

    #[test]
    fn whole_loss_with_the_options_off_the_default() {
        check_config(&ModelConfig {
            ordered_modes: true,
            ranker_sees_paths: false,
            trajectory_base: rankformer::TrajectoryBase::LastPosition,
            ..tiny(true)
        });
    }
}

#[test]
fn adamw_steps_fit_a_tiny_batch() {
    use nn::optim::{AdamW, AdamWConfig, clip_grad_norm};
    let mut store = ParamStore::<f32>::new();
    let model = RankFormer::new(&mut store, &tiny(true), &mut ChaCha8Rng::seed_from_u64(5));
    let x64 = input();
    let to32 = |t: &autograd::Tensor<f64>| {
        autograd::Tensor::from_vec(t.data().iter().map(|&v| v as f32).collect(), t.shape())
    };
    let x = ModelInput::<f32> {
        scenes: x64.scenes,
        agents: x64.agents,
        obs: x64.obs,
        local: to32(&x64.local),
        frame_angle: x64.frame_angle.clone(),
        frame_scale: x64.frame_scale.clone(),
        world: to32(&x64.world),
        obs_mask: x64.obs_mask.clone(),
        encoded: x64.encoded.clone(),
        real: x64.real.clone(),
        last_obs: x64.last_obs.clone(),
        target: x64.target.clone(),
        future: to32(&x64.future),
        future_mask: x64.future_mask.clone(),
        base_velocity: to32(&x64.base_velocity),
    };
    let mut opt = AdamW::new(AdamWConfig::default(), &store);
    let mut losses = Vec::new();
    let mut probs = Vec::new();
    for step in 0..150 {
        let tape = Tape::new();
        let p = store.bind(&tape, Mode::Train { seed: step });
        let loss = rankformer_loss(
            &model.forward(&p, &x),
            &x,
            0.0,
            1.0,
            rankformer::TrajDistance::Mse,
            None,
        );
        losses.push(loss.traj);
        probs.push(loss.prob);
        let mut grads = p.gradients(&tape.backward(&loss.total));
        clip_grad_norm(&mut grads, 1.0);
        drop(p);
        opt.update(&mut store, &grads, 3e-3);
    }
    assert!(losses.iter().all(|l| l.is_finite()));
    assert!(
        losses[149] < 0.1 * losses[0],
        "L_traj {} → {}",
        losses[0],
        losses[149]
    );
    // The ranker learns which mode wins: L_prob falls well below the uniform ln K.
    let uniform = (tiny(true).k as f32).ln();
    assert!(
        probs[149] < 0.3 * uniform,
        "L_prob {} → {} (uniform {uniform})",
        probs[0],
        probs[149]
    );
}

#[test]
fn a_separate_ranker_keeps_l_prob_out_of_the_trajectory_branch() {
    let x = input();
    for separate in [false, true] {
        let config = ModelConfig {
            separate_ranker: separate,
            ..tiny(true)
        };
        let mut store = ParamStore::<f64>::new();
        let model = RankFormer::new(&mut store, &config, &mut ChaCha8Rng::seed_from_u64(5));
        let tape = Tape::new();
        let p = store.bind(&tape, Mode::Eval);
        let out = model.forward(&p, &x);
        let grads = p.gradients(&tape.backward(&rankformer_prob_only(&out, &x)));
        let norm = |prefix: &str| -> f64 {
            store
                .iter()
                .zip(&grads)
                .filter(|(q, _)| q.name.starts_with(prefix))
                .map(|(_, g)| g.data().iter().map(|v| v * v).sum::<f64>())
                .sum::<f64>()
                .sqrt()
        };
        assert!(norm("ranker.score") > 0.0);
        let trajectory_branch = norm("decoder.") + norm("encoder.");
        if separate {
            assert_eq!(trajectory_branch, 0.0);
        } else {
            assert!(trajectory_branch > 0.0);
        }
    }
}

/// `L_prob` alone: `−mean_i log π_{i,w_i}` with the winners of `rankformer_loss` at ε = 0.
fn rankformer_prob_only(out: &rankformer::ModelOutput<f64>, x: &ModelInput<f64>) -> Var<f64> {
    // L = L_traj + α·L_prob; with α = 0 the total is L_traj, so L_prob = (L(α=1) − L(α=0)).
    let with = rankformer_loss(out, x, 0.0, 1.0, rankformer::TrajDistance::Mse, None).total;
    let without = rankformer_loss(out, x, 0.0, 0.0, rankformer::TrajDistance::Mse, None).total;
    with.sub(&without)
}

/// The soft ranking target: `L_prob = −mean_i Σ_k r_ik log π_ik` with
/// `r = (1 − ε)·softmax(−d/τ) + ε/K` recomputed here from the outputs; `L_traj` untouched; a
/// vanishing τ gives back the paper's winner target.
#[test]
fn soft_ranker_target_is_the_softmax_of_negative_distances() {
    let (store, model) = model(true);
    let x = input();
    let tape = Tape::no_grad();
    let out = model.forward(&store.bind(&tape, Mode::Eval), &x);
    let (eps, tau, k) = (0.2, 0.5, 3);
    let mse = rankformer::TrajDistance::Mse;
    let soft = rankformer_loss(&out, &x, eps, 1.0, mse, Some(tau));
    let hard = rankformer_loss(&out, &x, eps, 1.0, mse, None);
    assert_eq!(soft.traj, hard.traj);

    let (traj, lp, future) = (out.traj.value(), out.log_probs.value(), &x.future);
    let pred = traj.shape()[2];
    let mut expected = 0.0;
    let mut targets = 0;
    for i in (0..x.real_agents()).filter(|&i| x.target[i]) {
        let d: Vec<f64> = (0..k)
            .map(|m| {
                let mut sum = 0.0;
                for s in 0..pred {
                    for c in 0..2 {
                        let y = traj.data()[((i * k + m) * pred + s) * 2 + c];
                        let t = future.data()[(i * pred + s) * 2 + c];
                        sum += (y - t).powi(2);
                    }
                }
                sum / (2 * pred) as f64
            })
            .collect();
        let w: Vec<f64> = d.iter().map(|v| (-v / tau).exp()).collect();
        let total: f64 = w.iter().sum();
        for (m, wm) in w.iter().enumerate() {
            let r = (1.0 - eps) * wm / total + eps / k as f64;
            expected -= r * lp.data()[i * k + m];
        }
        targets += 1;
    }
    expected /= targets as f64;
    assert!(
        (soft.prob - expected).abs() < 1e-12,
        "{} vs {expected}",
        soft.prob
    );
    assert!(
        (soft.prob - hard.prob).abs() > 1e-6,
        "τ = 0.5 should differ from the winner"
    );
    let sharp = rankformer_loss(&out, &x, eps, 1.0, mse, Some(1e-9));
    assert!((sharp.prob - hard.prob).abs() < 1e-9);
}

/// `L_traj` at ε = 0 with the L2 distance and an endpoint weight `w`, recomputed from the
/// outputs: the mean over targets of the smallest `mean_{s<n} d_s + w·d_{n−1}` over the modes,
/// `n` the target's present future frames (all of them for a whole future).
fn endpoint_l_traj(out: &rankformer::ModelOutput<f64>, x: &ModelInput<f64>, w: f64) -> f64 {
    let (k, pred) = (out.traj.value().shape()[1], out.traj.value().shape()[2]);
    let targets: Vec<usize> = (0..x.real_agents()).filter(|&i| x.target[i]).collect();
    let total: f64 = targets
        .iter()
        .map(|&i| {
            let n = (0..pred).filter(|&s| x.future_mask[i * pred + s]).count();
            (0..k)
                .map(|m| {
                    let step = |s: usize| step_l2(out, x, i, m, s);
                    (0..n).map(step).sum::<f64>() / n as f64 + w * step(n - 1)
                })
                .fold(f64::INFINITY, f64::min)
        })
        .sum();
    total / targets.len() as f64
}

/// A target whose future is cut short (agent 5 leaves after the first predicted frame): its
/// `d_ik` averages the steps it has and its endpoint term reads its last present step;
/// recomputed here from the outputs. The other targets' `d_ik` are the whole-future ones.
#[test]
fn a_partial_target_is_scored_on_the_frames_it_has() {
    let (store, model) = model_of(&tiny(true));
    let x = input_with_a_partial_target();
    let tape = Tape::no_grad();
    let out = model.forward(&store.bind(&tape, Mode::Eval), &x);
    let w = 0.7;
    let spec = rankformer::DistanceSpec {
        kind: rankformer::TrajDistance::L2,
        endpoint_weight: w,
    };
    let loss = rankformer_loss(&out, &x, 0.0, 1.0, spec, None);
    let pred = out.traj.value().shape()[2];
    let present = |i: usize| (0..pred).filter(|&s| x.future_mask[i * pred + s]).count();
    assert_eq!(
        (0..x.real_agents())
            .filter(|&i| x.target[i] && present(i) < pred)
            .map(present)
            .collect::<Vec<_>>(),
        vec![1],
        "one target has one of its {pred} future frames"
    );
    let expected = endpoint_l_traj(&out, &x, w);
    assert!(
        (loss.traj - expected).abs() < 1e-12,
        "{} vs {expected}",
        loss.traj
    );
    // Scored as if whole, the absent frame (zeros) would count: the loss differs.
    let mut whole = input_with_a_partial_target();
    whole.future_mask.iter_mut().for_each(|p| *p = true);
    let as_whole = rankformer_loss(&out, &whole, 0.0, 1.0, spec, None);
    assert!((as_whole.traj - loss.traj).abs() > 1e-6);
}

/// `d_ik = ADE_ik + w·FDE_ik` with the L2 distance: `L_traj` at ε = 0 is the mean over targets
/// of the smallest such sum, recomputed here from the outputs.
#[test]
fn endpoint_term_adds_the_last_steps_distance_to_the_winner_and_l_traj() {
    let (out, x) = tiny_outputs();
    let w = 0.7;
    let spec = rankformer::DistanceSpec {
        kind: rankformer::TrajDistance::L2,
        endpoint_weight: w,
    };
    let loss = rankformer_loss(&out, &x, 0.0, 1.0, spec, None);
    let expected = endpoint_l_traj(&out, &x, w);
    assert!(
        (loss.traj - expected).abs() < 1e-12,
        "{} vs {expected}",
        loss.traj
    );
    let plain = rankformer_loss(&out, &x, 0.0, 1.0, rankformer::TrajDistance::L2, None);
    assert!(
        loss.traj > plain.traj + 1e-6,
        "the endpoint term adds to L_traj"
    );
}

/// `L_div` is the mean over targets and ordered mode pairs `k ≠ l` of
/// `exp(−Σ_t |Ŷ_ikt − Ŷ_ilt|² / σ)`, recomputed here from the outputs: between 0 and 1, and
/// larger for a larger σ (every pair counts as nearer).
#[test]
fn diversity_term_is_the_mean_pairwise_repulsion_of_each_targets_modes() {
    let (out, x) = tiny_outputs();
    let (k, pred) = (out.traj.shape()[1], out.traj.shape()[2]);
    let paths = out.traj.value().data();
    let expected = |sigma: f64| {
        let mut total = 0.0;
        let mut targets = 0;
        for i in (0..x.real_agents()).filter(|&i| x.target[i]) {
            let path = |m: usize| &paths[(i * k + m) * pred * 2..][..pred * 2];
            for a in 0..k {
                for b in (0..k).filter(|&b| b != a) {
                    let d2: f64 = path(a)
                        .iter()
                        .zip(path(b))
                        .map(|(p, q)| (p - q).powi(2))
                        .sum();
                    total += (-d2 / sigma).exp() / (k * (k - 1)) as f64;
                }
            }
            targets += 1;
        }
        total / targets as f64
    };
    let mut last = 0.0;
    for sigma in [0.05, 4.0, 400.0] {
        let got = rankformer::diversity::diversity_term(&out, &x, sigma)
            .value()
            .item();
        let want = expected(sigma);
        assert!((got - want).abs() < 1e-12, "σ {sigma}: {got} vs {want}");
        assert!(got > last && got < 1.0, "σ {sigma}: {got} after {last}");
        last = got;
    }
}

#[test]
#[should_panic(expected = "sigma -1 is not a positive number")]
fn a_non_positive_diversity_sigma_panics_with_its_value() {
    let (out, x) = tiny_outputs();
    rankformer::diversity::diversity_term(&out, &x, -1.0);
}

#[test]
fn a_config_with_a_non_positive_diversity_sigma_is_refused_by_name() {
    let train = rankformer::train::TrainConfig {
        diversity_sigma: 0.0,
        ..Default::default()
    };
    let err = train.validate().unwrap_err();
    assert!(err.contains("train.diversity_sigma"), "{err}");
}

/// The top-1 term at ε = 0: `L_traj` is the mean over targets of the winner's distance plus
/// `λ` times the distance of the mode of highest `π`, recomputed here from the outputs, and
/// `L_prob` does not change.
#[test]
fn top1_term_adds_the_most_probable_modes_distance_to_l_traj() {
    let (out, x) = tiny_outputs();
    let lambda = 0.6;
    let mixing = rankformer::Mixing {
        eps: 0.0,
        nearest: None,
        top1_weight: lambda,
    };
    let l2 = rankformer::TrajDistance::L2;
    let loss = rankformer_loss(&out, &x, mixing, 1.0, l2, None);
    let plain = rankformer_loss(&out, &x, 0.0, 1.0, l2, None);
    let (lp, k, pred) = (out.log_probs.value(), 3, out.traj.value().shape()[2]);
    let (mut expected, mut targets, mut differs) = (0.0, 0, 0);
    for i in (0..x.real_agents()).filter(|&i| x.target[i]) {
        let ade =
            |m: usize| (0..pred).map(|s| step_l2(&out, &x, i, m, s)).sum::<f64>() / pred as f64;
        let best = (0..k).map(ade).fold(f64::INFINITY, f64::min);
        let top = (0..k)
            .max_by(|&a, &b| lp.data()[i * k + a].total_cmp(&lp.data()[i * k + b]))
            .unwrap();
        differs += usize::from(ade(top) > best);
        expected += best + lambda * ade(top);
        targets += 1;
    }
    expected /= targets as f64;
    assert!(
        (loss.traj - expected).abs() < 1e-12,
        "{} vs {expected}",
        loss.traj
    );
    assert!(
        differs > 0,
        "the fixture has a target whose top-1 is not its winner"
    );
    assert!(
        loss.traj > plain.traj + 1e-6,
        "the top-1 term adds to L_traj"
    );
    assert_eq!(
        loss.prob, plain.prob,
        "the ranker's target stays the winner"
    );
}

/// Evolving winner-takes-all: with `n = round(K^f)` nearest modes, `L_traj` is the mean over
/// targets of the mean distance of each target's `n` nearest modes, recomputed here from the
/// outputs for n = 1, 2, 3 (K = 3); `L_prob` does not change; n = 1 equals the hard winner.
#[test]
fn the_nearest_modes_share_l_traj_equally() {
    let (out, x) = tiny_outputs();
    let l2 = rankformer::TrajDistance::L2;
    let (k, pred) = (3, out.traj.value().shape()[2]);
    let eps = 0.3;
    let plain = rankformer_loss(&out, &x, eps, 1.0, l2, None);
    let mut seen = Vec::new();
    for (fraction, n) in [(0.0, 1), (0.5, 2), (0.7, 2), (1.0, 3)] {
        assert_eq!(rankformer::nearest_count(k, fraction), n);
        let mixing = rankformer::Mixing {
            eps,
            nearest: Some(fraction),
            top1_weight: 0.0,
        };
        let loss = rankformer_loss(&out, &x, mixing, 1.0, l2, None);
        let nearest_mean = |i: usize| {
            let mut ade: Vec<f64> = (0..k)
                .map(|m| (0..pred).map(|s| step_l2(&out, &x, i, m, s)).sum::<f64>() / pred as f64)
                .collect();
            ade.sort_by(f64::total_cmp);
            ade[..n].iter().sum::<f64>() / n as f64
        };
        let targets: Vec<usize> = (0..x.real_agents()).filter(|&i| x.target[i]).collect();
        let expected = targets.iter().map(|&i| nearest_mean(i)).sum::<f64>() / targets.len() as f64;
        assert!(
            (loss.traj - expected).abs() < 1e-12,
            "n = {n}: {} vs {expected}",
            loss.traj
        );
        assert_eq!(loss.prob, plain.prob, "the ranker's target stays ε-greedy");
        seen.push(loss.traj);
    }
    let hard = rankformer_loss(&out, &x, 0.0, 1.0, l2, None);
    assert!(
        (seen[0] - hard.traj).abs() < 1e-12,
        "n = 1 is the winner alone"
    );
    assert!(
        seen[0] < seen[1] && seen[1] <= seen[2] && seen[2] < seen[3],
        "sharing with farther modes adds to L_traj: {seen:?}"
    );
}

/// A nearest-modes fraction outside [0, 1] is a programmer error, named by the panic.
#[test]
#[should_panic(expected = "nearest-modes fraction 1.5 is not in [0, 1]")]
fn a_nearest_fraction_above_one_panics_with_its_value() {
    loss_of_tiny_outputs_at_eps_0(Some(1.5), 0.0);
}

/// `rankformer_loss` of the tiny model's outputs at ε = 0 with the L2 distance, the given
/// nearest-modes fraction and top-1 weight (for the tests of what it refuses).
fn loss_of_tiny_outputs_at_eps_0(nearest: Option<f64>, top1_weight: f64) {
    let (out, x) = tiny_outputs();
    let mixing = rankformer::Mixing {
        eps: 0.0,
        nearest,
        top1_weight,
    };
    let _ = rankformer_loss(&out, &x, mixing, 1.0, rankformer::TrajDistance::L2, None);
}

/// The trainer's mixing under `winner_mixing = "evolving"`: the fraction is `ε/ε_start`, so
/// all K modes share at the start and the winner alone once ε is 0; the paper's mix has none.
#[test]
fn evolving_mixing_follows_the_eps_schedule() {
    use rankformer::train::{TrainConfig, WinnerMixing};
    let train = TrainConfig {
        winner_mixing: WinnerMixing::Evolving,
        eps_start: 0.5,
        ..Default::default()
    };
    let (start, end) = (train.eps_at(0, 100), train.eps_at(60, 100));
    assert_eq!(train.mixing_at(start).nearest, Some(1.0));
    assert_eq!(train.mixing_at(0.25).nearest, Some(0.5));
    assert_eq!(train.mixing_at(end).nearest, Some(0.0));
    assert_eq!(rankformer::nearest_count(20, 1.0), 20);
    assert_eq!(rankformer::nearest_count(20, 0.5), 4);
    assert_eq!(rankformer::nearest_count(20, 0.0), 1);
    assert_eq!(TrainConfig::default().mixing_at(0.3).nearest, None);
    let no_eps = TrainConfig {
        eps_start: 0.0,
        ..train.clone()
    };
    assert_eq!(no_eps.mixing_at(0.0).nearest, Some(0.0));
    let parsed =
        rankformer::train::RunConfig::from_toml("[train]\nwinner_mixing = \"evolving\"\n").unwrap();
    assert_eq!(parsed.train.winner_mixing, WinnerMixing::Evolving);
    let err =
        rankformer::train::RunConfig::from_toml("[train]\nwinner_mixing = \"soft\"\n").unwrap_err();
    assert!(
        err.contains("winner_mixing") || err.contains("unknown variant"),
        "{err}"
    );
}

/// A negative or NaN top-1 weight is a programmer error, named by the panic.
#[test]
#[should_panic(expected = "top-1 weight -0.5 is not a non-negative number")]
fn a_negative_top1_weight_panics_with_its_value() {
    loss_of_tiny_outputs_at_eps_0(None, -0.5);
}

/// A `[train]` table with a negative or NaN top-1 weight is refused, naming the field.
#[test]
fn a_config_with_a_negative_top1_weight_is_refused_by_name() {
    for bad in [-0.5, f64::NAN] {
        let train = rankformer::train::TrainConfig {
            top1_weight: bad,
            ..Default::default()
        };
        let err = train.validate().unwrap_err();
        assert!(
            err.contains("train.top1_weight") && err.contains("non-negative"),
            "{err}"
        );
    }
}
