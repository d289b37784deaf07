//! `train.window_balance`: each training target weighted by `n^(−b)`, `n` the targets of its
//! window, in both terms of the loss; 0 is the plain mean over targets, 1 the mean over
//! windows of each window's mean.

use autograd::{Tape, Tensor};
use rankformer::{
    AgentFrame, Decode, ModelInput, ModelOutput, TrajDistance, rankformer_loss,
    rankformer_loss_balanced,
};
use trajdata::batch::batch;
use trajdata::scene::{SceneConfig, scene};
use trajdata::window::{Window, WindowAgent};

/// A window of `agents` straight walkers, all of them targets.
fn window(seed: i64, agents: usize) -> Window {
    Window {
        file: format!("w{seed}.txt"),
        frames: (0..20).map(|f| 10 * (f + seed * 20)).collect(),
        agents: (0..agents)
            .map(|a| WindowAgent {
                id: a as i64,
                positions: (0..20)
                    .map(|t| Some([0.5 * t as f64, 2.0 * a as f64]))
                    .collect(),
                target: true,
            })
            .collect(),
    }
}

/// Scene 0 with three targets, scene 1 with one.
fn input() -> ModelInput<f64> {
    let cfg = SceneConfig::default();
    let (a, b) = (
        scene(&window(0, 3), &cfg, 0.0),
        scene(&window(1, 1), &cfg, 0.0),
    );
    ModelInput::from_batch_decoding(&batch(&[&a, &b], None), Decode::All, AgentFrame::Heading)
}

const K: usize = 2;

/// Every mode of target `i` off its future by `(offsets[i], 0)` at every step (so `d_ik` is
/// the offset, and mode 0 wins every tie), with `π_i0 = p0[i]`.
fn output(x: &ModelInput<f64>, tape: &Tape<f64>, offsets: &[f64], p0: &[f64]) -> ModelOutput<f64> {
    let (m, pred) = (x.real_agents(), 12);
    let future = x.future.data().to_vec();
    let traj = Tensor::from_fn(&[m, K, pred, 2], |f| {
        let (mi, rest) = (f / (K * pred * 2), f % (pred * 2));
        future[mi * pred * 2 + rest] + if rest % 2 == 0 { offsets[mi] } else { 0.0 }
    });
    let log_probs = Tensor::from_fn(&[m, K], |f| {
        let p = p0[f / K];
        if f % K == 0 { p.ln() } else { (1.0 - p).ln() }
    });
    ModelOutput {
        traj: tape.leaf(traj),
        log_probs: tape.leaf(log_probs),
        winner_paths: None,
    }
}

#[test]
fn targets_weigh_by_their_windows_target_count() {
    let x = input();
    assert_eq!(x.real_agents(), 4);
    let tape = Tape::no_grad();
    let (offsets, p0) = ([0.1, 0.2, 0.3, 1.0], [0.5, 0.6, 0.7, 0.2]);
    let out = output(&x, &tape, &offsets, &p0);
    let loss = |b: f64| rankformer_loss_balanced(&out, &x, 0.0, 1.0, TrajDistance::L2, None, b);
    let weighted = |w: [f64; 4]| {
        let total: f64 = w.iter().sum();
        let traj: f64 = w.iter().zip(&offsets).map(|(w, d)| w * d).sum::<f64>() / total;
        let prob: f64 = -w.iter().zip(&p0).map(|(w, p)| w * p.ln()).sum::<f64>() / total;
        (traj, prob)
    };
    let third = 3f64.powf(-0.5);
    for (b, w) in [
        (0.0, [1.0; 4]),
        (1.0, [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0, 1.0]),
        (0.5, [third, third, third, 1.0]),
    ] {
        let l = loss(b);
        let (traj, prob) = weighted(w);
        // (L2 distances carry the 1e-6 guard under the square root.)
        assert!(
            (l.traj - traj).abs() < 1e-5,
            "b = {b}: L_traj {} ≠ {traj}",
            l.traj
        );
        assert!(
            (l.prob - prob).abs() < 1e-12,
            "b = {b}: L_prob {} ≠ {prob}",
            l.prob
        );
        assert!((l.total.value().item() - traj - prob).abs() < 1e-5);
    }
    // 0 is the plain loss, bit for bit.
    let plain = rankformer_loss(&out, &x, 0.0, 1.0, TrajDistance::L2, None);
    assert_eq!(plain.total.value().item(), loss(0.0).total.value().item());
    // Window-balanced: scene 1's lone target counts as much as scene 0's three together.
    assert!((loss(1.0).traj - (0.2 + 1.0) / 2.0).abs() < 1e-5);
}

#[test]
#[should_panic(expected = "window balance 1.5 is not in [0, 1]")]
fn a_balance_outside_zero_to_one_is_refused() {
    let x = input();
    let tape = Tape::no_grad();
    let out = output(&x, &tape, &[0.1; 4], &[0.5; 4]);
    rankformer_loss_balanced(&out, &x, 0.0, 1.0, TrajDistance::L2, None, 1.5);
}

#[test]
fn a_config_with_a_balance_outside_zero_to_one_is_refused_by_name() {
    for bad in [-0.1, 1.01, f64::NAN] {
        let train = rankformer::train::TrainConfig {
            window_balance: bad,
            ..Default::default()
        };
        let err = train.validate().unwrap_err();
        assert!(err.starts_with("train.window_balance:"), "{err}");
    }
    let ok = rankformer::train::TrainConfig {
        window_balance: 1.0,
        ..Default::default()
    };
    assert_eq!(ok.validate(), Ok(()));
}
