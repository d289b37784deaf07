//! Hard winner-takes-all loss with ε-greedy mixing: `L = L_traj + α·L_prob`.

use autograd::{Float, Tensor, Var};

use crate::input::ModelInput;
use crate::model::ModelOutput;

/// The loss and its parts (the parts detached, for logging).
pub struct Loss<T: Float> {
    /// `L_traj + α·L_prob`, differentiable.
    pub total: Var<T>,
    /// `L_prob` alone, differentiable (what training the ranker alone descends).
    pub prob_term: Var<T>,
    /// `L_traj` value.
    pub traj: T,
    /// `L_prob` value.
    pub prob: T,
}

/// How `d_ik`, the distance of mode `k` to agent `i`'s future, is measured.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrajDistance {
    /// The paper's: mean squared error over the steps and both coordinates.
    #[default]
    Mse,
    /// Mean Euclidean distance over the steps (the ADE itself; `√(|Δ|² + 10⁻⁶)` so its
    /// gradient stays finite at zero).
    L2,
}

/// `d_ik` in full: the per-step measure, plus an optional endpoint term.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DistanceSpec {
    /// How each step is measured and averaged.
    pub kind: TrajDistance,
    /// Weight `w` of the last step's distance added to the average: `d_ik = ADE + w·FDE`
    /// (squared error of the last step for [`TrajDistance::Mse`]). 0 is the paper's `d_ik`.
    pub endpoint_weight: f64,
}

impl From<TrajDistance> for DistanceSpec {
    fn from(kind: TrajDistance) -> Self {
        Self {
            kind,
            endpoint_weight: 0.0,
        }
    }
}

/// How the modes' distances are weighted in `L_traj`: ε-greedy mixing over the winner (or
/// the nearest modes sharing it), and an optional term for the mode the ranker would pick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mixing {
    /// ε: every mode gets `ε/K` of each target's weight, the winner `1 − ε` more (in `L_prob`
    /// always; in `L_traj` unless `nearest` is set).
    pub eps: f64,
    /// Not in the paper: evolving winner-takes-all (Makansi et al., CVPR 2019). `Some(f)`,
    /// `f ∈ [0, 1]`: in `L_traj` the `n = round(K^f)` modes nearest each target share its
    /// weight equally (`1/n` each; ties by mode index), instead of the ε-greedy mix: all K
    /// modes at `f = 1`, the mode of smallest `d_ik` alone at `f = 0` (nearness is by
    /// `d_ik`, the modes' own paths, also where anchored modes pick the ranker's winner by
    /// their anchors). `None`: the ε-greedy mix.
    pub nearest: Option<f64>,
    /// Not in the paper: weight `λ` of the top-1 term. The mode of highest `π_ik` (no
    /// gradient through the choice) gets `λ` more weight on every target, so that the single
    /// prediction the model gives is trained on every future, not only on those it wins.
    /// 0 is the paper's loss; at K = 1 (where that mode is the winner) the term is left out.
    pub top1_weight: f64,
}

impl From<f64> for Mixing {
    fn from(eps: f64) -> Self {
        Self {
            eps,
            nearest: None,
            top1_weight: 0.0,
        }
    }
}

/// `d_ik = MSE(Ŷ_ik, Y_i)` (or the mean L2 distance, see [`TrajDistance`]) over the predicted
/// steps and both coordinates for every target agent `i` and mode `k`; `w_i = argmin_k d_ik`
/// (no gradient); `q = (1 − ε)·onehot(w) + ε/K`; `L_traj = mean_i Σ_k q_ik d_ik`,
/// `L_prob = −mean_i Σ_k r_ik log π_ik` with `r = q` (the paper's), or, given a
/// `ranker_temperature` τ, the soft target `r = (1 − ε)·softmax_k(−d_ik/τ) + ε/K` (no
/// gradient): the ranker then learns how close each mode comes, not only which one is
/// closest. When the output carries `winner_paths` (anchored modes), `w_i` is the mode whose
/// path there is nearest the future instead. With an endpoint weight `w` (see
/// [`DistanceSpec`]), `d_ik` gains `w` times the last step's distance. With `nearest` (see
/// [`Mixing`]), `L_traj`'s `q_ik` is `1/n` on the `n` modes of smallest `d_ik` and 0 elsewhere
/// (`r` stays the ε-greedy winner target). With a top-1 weight `λ` (see [`Mixing`]), `q_ik`
/// gains `λ` at `t_i = argmax_k π_ik` (`r` does not: the ranker's target stays the winner); at
/// K = 1, where `t_i` is the winner, the term is left out. A target whose future is cut short
/// (`input.future_mask`, training's partial targets) averages its present steps, and its
/// endpoint term reads its last present step.
///
/// # Panics
/// If the batch has no target agent, τ is not positive, λ is negative or not finite, the
/// `nearest` fraction is outside `[0, 1]`, a target has no future frame, or anchored modes
/// meet a target whose future is cut short.
#[track_caller]
pub fn rankformer_loss<T: Float>(
    out: &ModelOutput<T>,
    input: &ModelInput<T>,
    mixing: impl Into<Mixing>,
    alpha: f64,
    distance: impl Into<DistanceSpec>,
    ranker_temperature: Option<f64>,
) -> Loss<T> {
    rankformer_loss_balanced(out, input, mixing, alpha, distance, ranker_temperature, 0.0)
}

/// The weight of a window of `targets` targets in a batch's loss under `train.window_balance
/// = b`: `targets^(1 − b)` (each of its targets weighs `targets^(−b)`). `b = 0`: its target
/// count (every target counts the same); `b = 1`: 1 (every window counts the same).
pub fn window_mass(targets: usize, balance: f64) -> f64 {
    (targets as f64).powf(1.0 - balance)
}

/// [`rankformer_loss`] with each target weighted by `n^(−balance)`, `n` the targets of its
/// scene in the batch (weights of mean 1 over the batch's targets), in `L_traj` and
/// `L_prob` alike: `balance = 0` is the plain mean over targets (the paper's), `balance = 1`
/// the mean over scenes of each scene's mean, so that a crowd's many targets do not outweigh
/// a sparse scene's few.
///
/// # Panics
/// As [`rankformer_loss`]; also if `balance` is not in `[0, 1]`.
#[track_caller]
pub fn rankformer_loss_balanced<T: Float>(
    out: &ModelOutput<T>,
    input: &ModelInput<T>,
    mixing: impl Into<Mixing>,
    alpha: f64,
    distance: impl Into<DistanceSpec>,
    ranker_temperature: Option<f64>,
    balance: f64,
) -> Loss<T> {
    assert!(
        (0.0..=1.0).contains(&balance),
        "rankformer_loss: window balance {balance} is not in [0, 1]"
    );
    let distance = distance.into();
    let Mixing {
        eps,
        nearest,
        top1_weight,
    } = mixing.into();
    assert!(
        top1_weight.is_finite() && top1_weight >= 0.0,
        "rankformer_loss: top-1 weight {top1_weight} is not a non-negative number"
    );
    if let Some(f) = nearest {
        assert!(
            (0.0..=1.0).contains(&f),
            "rankformer_loss: nearest-modes fraction {f} is not in [0, 1]"
        );
    }
    let targets: Vec<usize> = (0..input.real_agents())
        .filter(|&i| input.target[i])
        .collect();
    assert!(
        !targets.is_empty(),
        "rankformer_loss: the batch has no target agent"
    );
    let (mt, k) = (targets.len(), out.log_probs.shape()[1]);
    let pred = out.traj.shape()[2];
    let traj = out.traj.index_select(0, &targets);
    let truth = out
        .traj
        .constant_like(input.future.reshape(&[input.real_agents(), 1, pred, 2]))
        .index_select(0, &targets);
    let sq = traj.sub(&truth).square();
    // Per-step distances [Mt, K, P]: squared errors averaged over the coordinates, or the
    // Euclidean distance.
    let step = match distance.kind {
        TrajDistance::Mse => sq.mean(&[3], false),
        TrajDistance::L2 => sq.sum(&[3], false).add_scalar(T::from_f64(1e-6)).sqrt(),
    };
    // Training targets whose future is cut short (`trajdata::partial`) average the steps
    // they have, and their endpoint is their last present step. With every future whole
    // (evaluation, and training without partial targets) the plain mean and last step.
    let present: Vec<&[bool]> = targets
        .iter()
        .map(|&i| &input.future_mask[i * pred..(i + 1) * pred])
        .collect();
    let partial = present.iter().any(|m| !m.iter().all(|&p| p));
    let counts: Vec<usize> = present
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let count = m.iter().filter(|&&p| p).count();
            assert!(count > 0, "rankformer_loss: target {i} has no future frame");
            count
        })
        .collect();
    let mut d = if partial {
        let weights = Tensor::from_fn(&[mt, 1, pred], |f| {
            if present[f / pred][f % pred] {
                T::ONE / T::from_usize(counts[f / pred])
            } else {
                T::ZERO
            }
        });
        step.mul(&step.constant_like(weights)).sum(&[2], false)
    } else {
        step.mean(&[2], false)
    };
    if distance.endpoint_weight != 0.0 {
        let end = if partial {
            let lasts: Vec<usize> = present
                .iter()
                .map(|m| m.iter().rposition(|&p| p).unwrap_or(0))
                .collect();
            let last = Tensor::from_fn(&[mt, 1, pred], |f| {
                if f % pred == lasts[f / pred] {
                    T::ONE
                } else {
                    T::ZERO
                }
            });
            step.mul(&step.constant_like(last)).sum(&[2], false)
        } else {
            step.narrow(2, pred - 1, 1).reshape(&[mt, k])
        };
        d = d.add(&end.mul_scalar(T::from_f64(distance.endpoint_weight)));
    }
    assert!(
        !(partial && out.winner_paths.is_some()),
        "rankformer_loss: anchored modes pick winners by whole futures; this batch has \
         targets whose future is cut short"
    );
    let winners = match &out.winner_paths {
        None => d.argmin(1),
        Some(paths) => reference_winners(paths, &input.future, &targets),
    };
    let (eps_t, k_t) = (T::from_f64(eps), T::from_usize(k));
    let q = Tensor::from_fn(&[mt, k], |f| {
        let base = eps_t / k_t;
        if winners.data()[f / k] == f % k {
            T::ONE - eps_t + base
        } else {
            base
        }
    });
    let log_probs = out.log_probs.index_select(0, &targets);
    let r = match ranker_temperature {
        None => q.clone(),
        Some(tau) => soft_target(d.value(), tau, eps),
    };
    let q = match nearest {
        None => q,
        Some(f) => nearest_share(d.value(), nearest_count(k, f)),
    };
    // At K = 1 the most probable mode is the winner: the term would only rescale `L_traj`.
    let q = if top1_weight == 0.0 || k == 1 {
        q
    } else {
        let top1 = log_probs.argmax(1);
        let lambda = T::from_f64(top1_weight);
        Tensor::from_fn(&[mt, k], |f| {
            let w = q.data()[f];
            if top1.data()[f / k] == f % k {
                w + lambda
            } else {
                w
            }
        })
    };
    let (q, r) = if balance == 0.0 {
        (q, r)
    } else {
        let w = target_weights(input, &targets, balance);
        let by_target = |mut t: Tensor<T>| {
            for (f, v) in t.data_mut().iter_mut().enumerate() {
                *v *= T::from_f64(w[f / k]);
            }
            t
        };
        (by_target(q), by_target(r))
    };
    let q = d.constant_like(q);
    let r = d.constant_like(r);
    let l_traj = d.mul(&q).sum(&[1], false).mean_all();
    let l_prob = log_probs.mul(&r).sum(&[1], false).mean_all().neg();
    let total = l_traj.add(&l_prob.mul_scalar(T::from_f64(alpha)));
    Loss {
        traj: l_traj.value().item(),
        prob: l_prob.value().item(),
        total,
        prob_term: l_prob,
    }
}

/// Each of `targets` (decoded agents) weighted by `n^(−balance)`, `n` the targets of its
/// scene among them, scaled to a mean of 1.
fn target_weights<T: Float>(input: &ModelInput<T>, targets: &[usize], balance: f64) -> Vec<f64> {
    let scene = |mi: usize| input.real[mi] / input.agents.max(1);
    let mut per_scene = vec![0usize; input.scenes.max(1)];
    for &mi in targets {
        per_scene[scene(mi)] += 1;
    }
    let raw: Vec<f64> = targets
        .iter()
        .map(|&mi| (per_scene[scene(mi)] as f64).powf(-balance))
        .collect();
    let mean = raw.iter().sum::<f64>() / raw.len() as f64;
    raw.iter().map(|w| w / mean).collect()
}

/// Per target (rows `targets` of `paths` `[M, K, P, 2]` and `future` `[M, P, 2]`): the mode
/// whose path is nearest the future by mean Euclidean distance.
fn reference_winners<T: Float>(
    paths: &Tensor<T>,
    future: &Tensor<T>,
    targets: &[usize],
) -> Tensor<usize> {
    let (k, pred) = (paths.shape()[1], paths.shape()[2]);
    let (pd, fd) = (paths.data(), future.data());
    let best: Vec<usize> = targets
        .iter()
        .map(|&mi| {
            let fut = &fd[mi * pred * 2..][..pred * 2];
            let dist = |kk: usize| -> f64 {
                let path = &pd[(mi * k + kk) * pred * 2..][..pred * 2];
                path.chunks(2)
                    .zip(fut.chunks(2))
                    .map(|(a, b)| (a[0] - b[0]).to_f64().hypot((a[1] - b[1]).to_f64()))
                    .sum()
            };
            (0..k)
                .map(|kk| (kk, dist(kk)))
                .fold(
                    (0, f64::INFINITY),
                    |b, (kk, v)| if v < b.1 { (kk, v) } else { b },
                )
                .0
        })
        .collect();
    Tensor::from_vec(best, &[targets.len()])
}

/// How many modes share a target's weight under evolving winner-takes-all: `round(K^f)`,
/// between 1 and `K`.
pub fn nearest_count(k: usize, fraction: f64) -> usize {
    ((k as f64).powf(fraction).round() as usize).clamp(1, k.max(1))
}

/// `1/n` on the `n` smallest entries of each row of `d` (`[M, K]`; ties to the lower mode
/// index), 0 elsewhere.
fn nearest_share<T: Float>(d: &Tensor<T>, n: usize) -> Tensor<T> {
    let k = d.shape()[1];
    let share = T::from_f64(1.0 / n as f64);
    let mut out = vec![T::ZERO; d.numel()];
    for (row, w) in d.data().chunks(k).zip(out.chunks_mut(k)) {
        let mut order: Vec<usize> = (0..k).collect();
        order.sort_by(|&a, &b| row[a].to_f64().total_cmp(&row[b].to_f64()).then(a.cmp(&b)));
        for &m in &order[..n] {
            w[m] = share;
        }
    }
    Tensor::from_vec(out, d.shape())
}

/// `(1 − ε)·softmax_k(−d_ik/τ) + ε/K` per row of `d` (`[M, K]`).
#[track_caller]
fn soft_target<T: Float>(d: &Tensor<T>, tau: f64, eps: f64) -> Tensor<T> {
    assert!(
        tau.is_finite() && tau > 0.0,
        "rankformer_loss: ranker temperature {tau} is not a positive number"
    );
    let k = d.shape()[1];
    let mut out = Vec::with_capacity(d.numel());
    for row in d.data().chunks(k) {
        let best = row.iter().map(|v| v.to_f64()).fold(f64::INFINITY, f64::min);
        let w: Vec<f64> = row
            .iter()
            .map(|v| (-(v.to_f64() - best) / tau).exp())
            .collect();
        let total: f64 = w.iter().sum();
        out.extend(
            w.iter()
                .map(|x| T::from_f64((1.0 - eps) * x / total + eps / k as f64)),
        );
    }
    Tensor::from_vec(out, d.shape())
}
