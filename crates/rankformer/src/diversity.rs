//! Not in the paper: a diversity term over each target's K proposals, the repulsion of
//! AgentFormer's DLow sampler (Yuan et al., ICCV 2021; Yuan & Kitani, ECCV 2020) applied to
//! the decoder's deterministic modes: `L_div = mean_i mean_{k≠l} exp(−D²_ikl / σ)`, with
//! `D²_ikl = Σ_t |Ŷ_ikt − Ŷ_ilt|²` the squared distance of two whole paths (metres², summed
//! over the predicted steps). Winner-takes-all trains each target's nearest mode only, so
//! modes that start close stay close and cover the same future; the term pushes apart
//! near-duplicates (pairs within about `√σ` of each other) and leaves distant pairs alone.

use autograd::{Float, Var};

use crate::input::ModelInput;
use crate::model::ModelOutput;

/// The term's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Diversity {
    /// Weight `w` of `L_div` in the loss (`L = L_traj + α·L_prob + w·L_div`).
    pub weight: f64,
    /// `σ` in metres²: the squared path distance at which a pair's repulsion falls to
    /// `1/e` of its value at zero.
    pub sigma: f64,
}

/// `L_div` of the target agents' proposals (`out.traj` `[M, K, T_pred, 2]`), differentiable;
/// 0 at K = 1 (no pair).
///
/// # Panics
/// If the batch has no target agent or `sigma` is not a positive number.
#[track_caller]
pub fn diversity_term<T: Float>(out: &ModelOutput<T>, input: &ModelInput<T>, sigma: f64) -> Var<T> {
    assert!(
        sigma.is_finite() && sigma > 0.0,
        "diversity_term: sigma {sigma} is not a positive number"
    );
    let targets: Vec<usize> = (0..input.real_agents())
        .filter(|&i| input.target[i])
        .collect();
    assert!(
        !targets.is_empty(),
        "diversity_term: the batch has no target agent"
    );
    let shape = out.traj.shape();
    let (mt, k, flat) = (targets.len(), shape[1], shape[2] * shape[3]);
    let paths = out.traj.index_select(0, &targets).reshape(&[mt, k, flat]);
    if k < 2 {
        return paths.sum_all().mul_scalar(T::ZERO);
    }
    // [Mt, K, K]: every ordered pair, the diagonal (exp 0 = 1, no gradient) taken out below.
    let d2 = paths
        .reshape(&[mt, k, 1, flat])
        .sub(&paths.reshape(&[mt, 1, k, flat]))
        .square()
        .sum(&[3], false);
    let near = d2.mul_scalar(T::from_f64(-1.0 / sigma)).exp();
    let pairs = (k * (k - 1)) as f64;
    near.sum_all()
        .add_scalar(T::from_f64(-((mt * k) as f64)))
        .mul_scalar(T::from_f64(1.0 / (pairs * mt as f64)))
}
