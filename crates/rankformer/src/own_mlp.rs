//! The learned baseline: an MLP over the agent's own observed states (no neighbours, no
//! attention), trained by the RankFormer's loss in the same agent frame.

use autograd::{Float, Tensor};
use nn::{Activation, Binding, Mlp, ParamStore};
use rand::Rng;
use trajdata::scene::STATE_DIM;

use crate::config::ModelConfig;
use crate::input::ModelInput;
use crate::model::residual_basis::residual_paths;
use crate::model::{ModelOutput, on_trajectory_base};

/// Per observed frame: the 7 state values and a presence bit.
pub(crate) const FRAME_WIDTH: usize = STATE_DIM + 1;

/// The decoded agents' own observed histories, flattened: `[M, T·8]` (per frame the state in
/// the agent's frame and a presence bit, zeros where absent).
pub(crate) fn own_histories<T: Float>(input: &ModelInput<T>) -> Tensor<T> {
    let (t, m) = (input.obs, input.real_agents());
    let local = input.local.data();
    let mut flat = vec![T::ZERO; m * t * FRAME_WIDTH];
    for (mi, &slot) in input.real.iter().enumerate() {
        for ti in 0..t {
            if !input.obs_mask[slot * t + ti] {
                continue;
            }
            let state = &local[(slot * t + ti) * STATE_DIM..][..STATE_DIM];
            let at = (mi * t + ti) * FRAME_WIDTH;
            flat[at..at + STATE_DIM].copy_from_slice(state);
            flat[at + STATE_DIM] = T::ONE;
        }
    }
    Tensor::from_vec(flat, &[m, t * FRAME_WIDTH])
}

/// `paths`: `T·8 → ffn → ffn → K·2·T_pred`; `scores`: `T·8 → ffn → K`.
#[derive(Clone, Debug)]
pub(crate) struct OwnMlp {
    paths: Mlp,
    scores: Mlp,
}

impl OwnMlp {
    /// Builds the two MLPs (`mlp.paths`, `mlp.scores`) into `store`.
    pub(crate) fn new<T: Float, R: Rng + ?Sized>(
        store: &mut ParamStore<T>,
        config: &ModelConfig,
        rng: &mut R,
    ) -> Self {
        let width = config.obs * FRAME_WIDTH;
        let (h, k) = (config.ffn, config.k);
        Self {
            paths: Mlp::new(
                store,
                "mlp.paths",
                &[width, h, h, k * config.residual_width()],
                Activation::Relu,
                rng,
            ),
            scores: Mlp::new(store, "mlp.scores", &[width, h, k], Activation::Relu, rng),
        }
    }

    /// `[M, K, T_pred, 2]` paths and `[M, K]` log-probabilities of the decoded agents.
    pub(crate) fn forward<T: Float>(
        &self,
        cfg: &ModelConfig,
        p: &Binding<T>,
        input: &ModelInput<T>,
    ) -> ModelOutput<T> {
        let m = input.real_agents();
        let flat = own_histories(input);
        let x = p.constant(flat);
        let residuals = residual_paths(cfg, p, &self.paths.forward(p, &x), m);
        let traj = on_trajectory_base(cfg, p, input, residuals);
        let log_probs = self.scores.forward(p, &x).log_softmax(-1);
        ModelOutput {
            traj,
            log_probs,
            winner_paths: None,
        }
    }
}
