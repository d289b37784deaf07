//! The parts of a training step every trainer shares: a batch of augmented windows as the
//! model's input, and one forward, loss and backward pass on a tape of its own. The
//! resumable trainer (`trainer/step.rs`), the ranker's tuning (`ranker_tune.rs`) and
//! `bench train` (`crate::bench`) run these, so what they time and train is one code path.

use autograd::{Tape, Tensor};
use nn::{Mode, ParamStore};
use trajdata::batch::batch;
use trajdata::scene::{SceneConfig, Transform, scene_transformed};
use trajdata::window::Window;

use super::config::TrainConfig;
use crate::config::ModelConfig;
use crate::diversity::{Diversity, diversity_term};
use crate::input::{Decode, ModelInput};
use crate::loss::{DistanceSpec, Mixing, rankformer_loss_balanced};
use crate::model::RankFormer;

/// The training input of `windows`, each moved as its [`Transform`] says, batched with the
/// training cap on context agents and decoding the targets only.
pub(crate) fn training_input<'w>(
    windows: impl IntoIterator<Item = (&'w Window, Transform)>,
    scene: &SceneConfig,
    train: &TrainConfig,
    model: &ModelConfig,
) -> ModelInput<f32> {
    let scenes: Vec<_> = windows
        .into_iter()
        .map(|(w, transform)| scene_transformed(w, scene, &transform))
        .collect();
    let refs: Vec<_> = scenes.iter().collect();
    ModelInput::for_model(&batch(&refs, train.max_agents), Decode::Targets, model)
}

/// Which part of the loss a pass descends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Descend {
    /// `L = L_traj + α·L_prob`: the whole model.
    Total,
    /// `L_prob` alone (the ranker's tuning, which updates the ranker only).
    Prob,
}

/// The loss a pass computes: the run's `α`, distance and ranking temperature, at ε.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LossSpec {
    /// ε of the ε-greedy winner mixing, and the top-1 term's weight.
    pub mixing: Mixing,
    /// `α`, the weight of `L_prob`.
    pub alpha: f64,
    /// How `d_ik` is measured.
    pub distance: DistanceSpec,
    /// The soft ranking target's temperature, if any.
    pub ranker_temperature: Option<f64>,
    /// The diversity term, if any (added to `L`).
    pub diversity: Option<Diversity>,
    /// `train.window_balance`: each target weighted by `n^(−b)`, `n` its window's targets.
    pub window_balance: f64,
    /// What is descended.
    pub descend: Descend,
}

impl LossSpec {
    /// The loss of `train` at `eps`, descending `descend`.
    pub(crate) fn of(train: &TrainConfig, eps: f64, descend: Descend) -> Self {
        Self {
            mixing: train.mixing_at(eps),
            alpha: train.alpha,
            distance: train.distance(),
            ranker_temperature: train.ranker_temperature,
            diversity: train.diversity(),
            window_balance: train.window_balance,
            descend,
        }
    }
}

/// What one pass gives: the gradient of the descended loss for every parameter of the store
/// (in store order), and the loss values.
pub(crate) struct PassResult {
    /// One gradient per parameter.
    pub grads: Vec<Tensor<f32>>,
    /// `L` (the whole loss, whatever is descended).
    pub total: f32,
    /// `L_traj`.
    pub traj: f32,
    /// `L_prob`.
    pub prob: f32,
}

/// Forward, loss and backward of `x` on a fresh tape, dropout (if any) seeded by `seed`.
pub(crate) fn forward_backward(
    model: &RankFormer,
    store: &ParamStore<f32>,
    x: &ModelInput<f32>,
    seed: u64,
    spec: LossSpec,
) -> PassResult {
    let tape = Tape::new();
    let p = store.bind(&tape, Mode::Train { seed });
    let out = model.forward(&p, x);
    let mut loss = rankformer_loss_balanced(
        &out,
        x,
        spec.mixing,
        spec.alpha,
        spec.distance,
        spec.ranker_temperature,
        spec.window_balance,
    );
    if let Some(div) = spec.diversity {
        let term = diversity_term(&out, x, div.sigma).mul_scalar(div.weight as f32);
        loss.total = loss.total.add(&term);
    }
    let descended = match spec.descend {
        Descend::Total => &loss.total,
        Descend::Prob => &loss.prob_term,
    };
    let grads = p.gradients(&tape.backward(descended));
    PassResult {
        grads,
        total: loss.total.value().item(),
        traj: loss.traj,
        prob: loss.prob,
    }
}
