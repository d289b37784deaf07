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

/// The frame each agent's own states (and its future) are expressed in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AgentFrame {
    /// Translated to the agent's last observed position (axes of the world). The default: on
    /// ETH/UCY the world axes carry each camera's walking directions (5-minute zara1 runs:
    /// test top-1/min ADE 0.482/0.294 translated, 0.533/0.316 heading-aligned).
    #[default]
    Translation,
    /// Translated, then rotated so the agent's last observed velocity points along +x
    /// (agents slower than [`MIN_ALIGN_SPEED`] keep the world axes). Modes then mean the same
    /// manoeuvre for every agent ("straight", "veer left").
    Heading,
}

/// Below this speed (m/s) at the last observed frame an agent's heading is noise and its
/// frame is not rotated.
pub const MIN_ALIGN_SPEED: f64 = 0.2;

/// A padded batch as tensors: `S` scenes × `N` agent slots × `T` observed frames.
#[derive(Clone, Debug)]
pub struct ModelInput<T> {
    /// Scenes `S`.
    pub scenes: usize,
    /// Agent slots `N`.
    pub agents: usize,
    /// Observed frames `T`.
    pub obs: usize,
    /// `[S, N, T, 7]` states relative to each agent's last observed position, in its
    /// [`AgentFrame`].
    pub local: Tensor<T>,
    /// `[S·N]` rotation (radians) from each slot's frame back to the world axes.
    pub frame_angle: Vec<f64>,
    /// `[S, N, T, 7]` world-frame states (for `Δs_ij`).
    pub world: Tensor<T>,
    /// `[S, N, T]` presence.
    pub obs_mask: Vec<bool>,
    /// Flat slots `s·N + a` of every real agent, in order: the `R` rows the encoder
    /// runs on (padding slots are never computed).
    pub encoded: Vec<usize>,
    /// Flat slots `s·N + a` of the `M` decoded agents, in order: the rows of every
    /// per-agent output.
    pub real: Vec<usize>,
    /// Last observed frame of each decoded agent.
    pub last_obs: Vec<usize>,
    /// Whether each decoded agent is scored.
    pub target: Vec<bool>,
    /// `[M, P, 2]` futures of the decoded agents in their own frames (zeros where absent).
    pub future: Tensor<T>,
}

impl<T: Float> ModelInput<T> {
    /// Converts a batch, decoding every real agent, in translated frames.
    pub fn from_batch(b: &Batch) -> Self {
        Self::from_batch_decoding(b, Decode::All, AgentFrame::Translation)
    }

    /// Converts a batch, decoding the agents `decode` selects, each agent's states and future
    /// in its `frame`.
    pub fn from_batch_decoding(b: &Batch, decode: Decode, frame: AgentFrame) -> Self {
        let (obs, pred) = (b.obs, b.pred);
        let slots = b.scenes * b.agents;
        let frame_angle: Vec<f64> = (0..slots)
            .map(|slot| {
                if frame == AgentFrame::Translation || !b.agent_mask[slot] {
                    return 0.0;
                }
                let st = &b.local[(slot * obs + b.last_obs[slot]) * STATE_DIM..][..STATE_DIM];
                let (vx, vy) = (st[2] as f64, st[3] as f64);
                if vx.hypot(vy) < MIN_ALIGN_SPEED {
                    0.0
                } else {
                    vy.atan2(vx)
                }
            })
            .collect();
        let mut local = b.local.clone();
        let mut future_all = b.future.clone();
        for (slot, &angle) in frame_angle.iter().enumerate() {
            if angle == 0.0 {
                continue;
            }
            let (sin, cos) = (-angle).sin_cos();
            let turn = |v: &mut [f32]| {
                let (x, y) = (v[0] as f64, v[1] as f64);
                v[0] = (cos * x - sin * y) as f32;
                v[1] = (sin * x + cos * y) as f32;
            };
            for t in 0..obs {
                if !b.obs_mask[slot * obs + t] {
                    continue;
                }
                let st = &mut local[(slot * obs + t) * STATE_DIM..][..STATE_DIM];
                let moving = st[2] != 0.0 || st[3] != 0.0;
                turn(&mut st[0..2]);
                turn(&mut st[2..4]);
                turn(&mut st[4..6]);
                if moving {
                    let h = st[6] as f64 - angle;
                    st[6] = (h.sin().atan2(h.cos())) as f32;
                }
            }
            for t in 0..pred {
                turn(&mut future_all[(slot * pred + t) * 2..][..2]);
            }
        }
        let convert = |v: &[f32], shape: &[usize]| {
            Tensor::from_vec(v.iter().map(|&x| T::from_f64(x as f64)).collect(), shape)
        };
        let real: Vec<usize> = (0..b.scenes * b.agents)
            .filter(|&i| b.agent_mask[i] && (decode == Decode::All || b.target[i]))
            .collect();
        let mut future = Vec::with_capacity(real.len() * pred * 2);
        for &slot in &real {
            future.extend(
                future_all[slot * pred * 2..(slot + 1) * pred * 2]
                    .iter()
                    .map(|&x| T::from_f64(x as f64)),
            );
        }
        let shape = [b.scenes, b.agents, b.obs, STATE_DIM];
        Self {
            scenes: b.scenes,
            agents: b.agents,
            obs: b.obs,
            encoded: (0..slots).filter(|&i| b.agent_mask[i]).collect(),
            local: convert(&local, &shape),
            frame_angle,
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
