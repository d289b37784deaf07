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
    /// Translated to the agent's last observed position (axes of the world): the paper's
    /// model ([`crate::ModelConfig::paper`]).
    Translation,
    /// The default of [`crate::ModelConfig`]. Translated, then rotated so the agent's last observed velocity points along +x
    /// (agents slower than [`MIN_ALIGN_SPEED`] keep the world axes). Modes then mean the same
    /// manoeuvre for every agent ("straight", "veer left").
    #[default]
    Heading,
    /// [`Heading`](Self::Heading), and every length the model reads for the agent (its own
    /// states, `Δs_ij` with it as the query, its neighbours' offsets and motion) divided by
    /// its observed speed `σ_i` ([`observed_speed`], at least [`MIN_SCALE_SPEED`]); its
    /// predicted displacements are multiplied back by `σ_i`. Scaling every length of a scene
    /// by `c` then scales every prediction by `c` (for agents above the floor), so a scene
    /// whose people walk twice as fast as the training scenes' is not outside what the model
    /// has seen (SingularTrajectory's normalisation).
    HeadingSpeed,
}

impl AgentFrame {
    /// Whether the frame turns each agent's axes to its heading.
    pub fn rotates(self) -> bool {
        matches!(self, Self::Heading | Self::HeadingSpeed)
    }
}

/// Below this speed (m/s) at the last observed frame an agent's heading is noise and its
/// frame is not rotated.
pub const MIN_ALIGN_SPEED: f64 = 0.2;

/// The smallest speed scale `σ_i` of [`AgentFrame::HeadingSpeed`] (dataset units per
/// second): a standing agent's lengths are divided by this, not by its near-zero speed.
pub const MIN_SCALE_SPEED: f64 = 0.5;

/// The mean observed speed of one agent: the mean of `|v_t|` over its present observed
/// frames (`local` `[T, 7]` states, velocities by backward differences, the first seen
/// frame repeating the first step). 0 when it is never present.
pub fn observed_speed<T: Float>(local: &[T], present: &[bool]) -> f64 {
    let (mut sum, mut frames) = (0.0, 0usize);
    for (t, _) in present.iter().enumerate().filter(|(_, p)| **p) {
        let st = &local[t * STATE_DIM..][..STATE_DIM];
        sum += st[2].to_f64().hypot(st[3].to_f64());
        frames += 1;
    }
    if frames == 0 {
        0.0
    } else {
        sum / frames as f64
    }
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
    /// `[S, N, T, 7]` states relative to each agent's last observed position, in its
    /// [`AgentFrame`].
    pub local: Tensor<T>,
    /// `[S·N]` rotation (radians) from each slot's frame back to the world axes.
    pub frame_angle: Vec<f64>,
    /// `[S·N]` length unit of each slot's frame (`σ_i` in [`AgentFrame::HeadingSpeed`],
    /// else 1): what the model reads for the agent is divided by it.
    pub frame_scale: Vec<f64>,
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
    /// `[M, P]` presence of each decoded agent in each predicted frame (a training target
    /// whose future is cut short, `trajdata::partial`, lacks its last frames).
    pub future_mask: Vec<bool>,
    /// `[M, 2]` the velocity each decoded agent's constant-velocity base extrapolates, in
    /// its frame and units: the mean of its last `velocity_steps` observed backward
    /// differences ([`observed_velocity`]; the last one alone by default).
    pub base_velocity: Tensor<T>,
}

/// The mean of the velocity states (`[T, 7]` rows of `states`, columns 2–3) of the last
/// `steps` observed frames up to `last` that are backward differences (the frame before is
/// present too; an agent's first seen frame only repeats its first step), or the velocity of
/// frame `last` alone when none is. `steps = 1` is exactly frame `last`'s velocity. Over `n`
/// consecutive frames the mean is `(x_last − x_{last−n}) / (n·dt)`, a backward difference
/// over `n` steps: it reads observed frames only.
///
/// # Panics
/// If `states` holds fewer than `last + 1` rows or `present` fewer than `last + 1` flags.
pub fn observed_velocity(states: &[f32], present: &[bool], last: usize, steps: usize) -> [f64; 2] {
    let at = |t: usize| {
        let st = &states[t * STATE_DIM..][..STATE_DIM];
        [st[2] as f64, st[3] as f64]
    };
    if steps <= 1 {
        return at(last);
    }
    let frames: Vec<usize> = (last.saturating_sub(steps - 1)..=last)
        .filter(|&t| t > 0 && present[t] && present[t - 1])
        .collect();
    if frames.is_empty() {
        return at(last);
    }
    let n = frames.len() as f64;
    let sum = frames.iter().fold([0.0, 0.0], |acc, &t| {
        let v = at(t);
        [acc[0] + v[0], acc[1] + v[1]]
    });
    [sum[0] / n, sum[1] / n]
}

impl<T: Float> ModelInput<T> {
    /// Converts a batch, decoding every real agent, in translated frames.
    pub fn from_batch(b: &Batch) -> Self {
        Self::from_batch_decoding(b, Decode::All, AgentFrame::Translation)
    }

    /// Converts a batch, decoding the agents `decode` selects, each agent's states and future
    /// in its `frame` (the future's lengths always in the batch's units), its heading and
    /// constant-velocity base from its last observed step.
    pub fn from_batch_decoding(b: &Batch, decode: Decode, frame: AgentFrame) -> Self {
        Self::from_batch_with(b, decode, frame, 1)
    }

    /// Converts a batch as `model` reads it: its [`AgentFrame`] and its
    /// `velocity_steps`.
    pub fn for_model(b: &Batch, decode: Decode, model: &crate::ModelConfig) -> Self {
        Self::from_batch_with(b, decode, model.agent_frame, model.velocity_steps)
    }

    /// [`Self::from_batch_decoding`] with each agent's heading (the turn of a rotating
    /// `frame`) and constant-velocity base read from the mean of its last
    /// `velocity_steps` observed steps ([`observed_velocity`]).
    pub fn from_batch_with(
        b: &Batch,
        decode: Decode,
        frame: AgentFrame,
        velocity_steps: usize,
    ) -> Self {
        let (obs, pred) = (b.obs, b.pred);
        let slots = b.scenes * b.agents;
        let frame_scale: Vec<f64> = (0..slots)
            .map(|slot| {
                if frame != AgentFrame::HeadingSpeed || !b.agent_mask[slot] {
                    return 1.0;
                }
                let states = &b.local[slot * obs * STATE_DIM..(slot + 1) * obs * STATE_DIM];
                let present = &b.obs_mask[slot * obs..(slot + 1) * obs];
                observed_speed(states, present).max(MIN_SCALE_SPEED)
            })
            .collect();
        let frame_angle: Vec<f64> = (0..slots)
            .map(|slot| {
                if !frame.rotates() || !b.agent_mask[slot] {
                    return 0.0;
                }
                let states = &b.local[slot * obs * STATE_DIM..(slot + 1) * obs * STATE_DIM];
                let present = &b.obs_mask[slot * obs..(slot + 1) * obs];
                let [vx, vy] = observed_velocity(states, present, b.last_obs[slot], velocity_steps);
                if vx.hypot(vy) < MIN_ALIGN_SPEED {
                    0.0
                } else {
                    vy.atan2(vx)
                }
            })
            .collect();
        let mut local = b.local.clone();
        let mut future_all = b.future.clone();
        for (slot, &scale) in frame_scale.iter().enumerate() {
            if scale == 1.0 {
                continue;
            }
            for t in (0..obs).filter(|&t| b.obs_mask[slot * obs + t]) {
                let st = &mut local[(slot * obs + t) * STATE_DIM..][..STATE_DIM];
                for v in &mut st[..6] {
                    *v = (*v as f64 / scale) as f32;
                }
            }
        }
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
        let base_velocity: Vec<T> = real
            .iter()
            .flat_map(|&slot| {
                let states = &local[slot * obs * STATE_DIM..(slot + 1) * obs * STATE_DIM];
                let present = &b.obs_mask[slot * obs..(slot + 1) * obs];
                observed_velocity(states, present, b.last_obs[slot], velocity_steps)
                    .map(T::from_f64)
            })
            .collect();
        let shape = [b.scenes, b.agents, b.obs, STATE_DIM];
        Self {
            base_velocity: Tensor::from_vec(base_velocity, &[real.len(), 2]),
            scenes: b.scenes,
            agents: b.agents,
            obs: b.obs,
            encoded: (0..slots).filter(|&i| b.agent_mask[i]).collect(),
            local: convert(&local, &shape),
            frame_angle,
            frame_scale,
            world: convert(&b.world, &shape),
            obs_mask: b.obs_mask.clone(),
            last_obs: real.iter().map(|&s| b.last_obs[s]).collect(),
            target: real.iter().map(|&s| b.target[s]).collect(),
            future: Tensor::from_vec(future, &[real.len(), pred, 2]),
            future_mask: real
                .iter()
                .flat_map(|&slot| {
                    b.future_mask[slot * pred..(slot + 1) * pred]
                        .iter()
                        .copied()
                })
                .collect(),
            real,
        }
    }

    /// Decoded agents `M`.
    pub fn real_agents(&self) -> usize {
        self.real.len()
    }
}
