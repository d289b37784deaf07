//! Model inputs built from a `trajdata` batch.

use autograd::{Float, Tensor};
use trajdata::batch::Batch;
use trajdata::scene::STATE_DIM;

/// Which agents the decoder and ranker predict for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Decode {
    /// Every real agent (what `predict` shows).
    #[default]
    All,
    /// Only the target agents, the ones the loss and the metrics score. The encoder still
    /// sees every agent; per-agent outputs do not depend on which other agents are decoded,
    /// so targets get identical predictions for less work.
    Targets,
}

/// A padded batch as tensors: `S` scenes × `N` agent slots × `T` observed frames.
#[derive(Clone, Debug)]
pub struct ModelInput<T> {
    /// Scenes `S`.
    pub scenes: usize,
    /// Agent slots `N`.
    pub agents: usize,
    /// Observed frames `T`.
    pub obs: usize,
    /// `[S, N, T, 7]` states relative to each agent's last observed position.
    pub local: Tensor<T>,
    /// `[S, N, T, 7]` world-frame states (for `Δs_ij`).
    pub world: Tensor<T>,
    /// `[S, N, T]` presence.
    pub obs_mask: Vec<bool>,
    /// Flat slots `s·N + a` of the `M` decoded agents, in order: the rows of every
    /// per-agent output.
    pub real: Vec<usize>,
    /// Last observed frame of each decoded agent.
    pub last_obs: Vec<usize>,
    /// Whether each decoded agent is scored.
    pub target: Vec<bool>,
    /// `[M, P, 2]` futures of the decoded agents in their local frames (zeros where absent).
    pub future: Tensor<T>,
}

impl<T: Float> ModelInput<T> {
    /// Converts a batch, decoding every real agent.
    pub fn from_batch(b: &Batch) -> Self {
        Self::from_batch_decoding(b, Decode::All)
    }

    /// Converts a batch, decoding the agents `decode` selects.
    pub fn from_batch_decoding(b: &Batch, decode: Decode) -> Self {
        let convert = |v: &[f32], shape: &[usize]| {
            Tensor::from_vec(v.iter().map(|&x| T::from_f64(x as f64)).collect(), shape)
        };
        let real: Vec<usize> = (0..b.scenes * b.agents)
            .filter(|&i| b.agent_mask[i] && (decode == Decode::All || b.target[i]))
            .collect();
        let pred = b.pred;
        let mut future = Vec::with_capacity(real.len() * pred * 2);
        for &slot in &real {
            future.extend(
                b.future[slot * pred * 2..(slot + 1) * pred * 2]
                    .iter()
                    .map(|&x| T::from_f64(x as f64)),
            );
        }
        let shape = [b.scenes, b.agents, b.obs, STATE_DIM];
        Self {
            scenes: b.scenes,
            agents: b.agents,
            obs: b.obs,
            local: convert(&b.local, &shape),
            world: convert(&b.world, &shape),
            obs_mask: b.obs_mask.clone(),
            last_obs: real.iter().map(|&s| b.last_obs[s]).collect(),
            target: real.iter().map(|&s| b.target[s]).collect(),
            future: Tensor::from_vec(future, &[real.len(), pred, 2]),
            real,
        }
    }

    /// Decoded agents `M`.
    pub fn real_agents(&self) -> usize {
        self.real.len()
    }
}
