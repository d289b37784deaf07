//! The RankFormer network: encoder (temporal and spatial attention with relative-motion
//! bias), trajectory decoder (K intention queries), path ranker (inter-modal attention).
//! Choices where the paper is vague follow `../shared/bench/torch_ref/model.py` so the two
//! can be timed on equal work; `docs/paper-map.md` lists them.
//!
//! Files: `layout` (where each packed token sits on the batch's grids), `relative` (the
//! pairwise `Δs_ij` the bias MLPs read), `transformer` (the layers) with its `encoder`,
//! `decoder` and `ranker` passes, `residual_basis` (a smooth output space, optional).

use autograd::{Float, Tensor, Var};
use nn::{Binding, ParamId, ParamStore};
use rand::Rng;
use trajdata::scene::STATE_DIM;

use crate::anchors::{ANCHORS_PARAM, Anchors};
use crate::config::{Architecture, ModelConfig, ResidualUnit, TrajectoryBase};
use crate::input::{AgentFrame, MIN_SCALE_SPEED, ModelInput, observed_speed};
use crate::own_mlp::OwnMlp;

mod layout;
mod relative;
pub(crate) mod residual_basis;
mod transformer;

use transformer::Transformer;

/// What the network predicts for the `M` real agents of a batch.
pub struct ModelOutput<T: Float> {
    /// `[M, K, T_pred, 2]` positions relative to each agent's last observed position, in its
    /// frame's axes and the data's units.
    pub traj: Var<T>,
    /// `[M, K]` log-probabilities of the modes.
    pub log_probs: Var<T>,
    /// `[M, K, T_pred, 2]` paths (like `traj`, no gradient) that decide each target's
    /// winner in place of the predictions: the anchored base paths under
    /// [`Anchors::KmeansAssigned`]; `None`, the predictions decide (hard WTA).
    pub winner_paths: Option<Tensor<T>>,
}

/// Which spatial attention layer an interpretation reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SpatialLayer {
    /// The path ranker's spatial block (the paper's figure).
    Ranker,
    /// Encoder layer `l`'s spatial block.
    Encoder(usize),
}

/// One spatial attention layer's probabilities and value norms on the `[S·T, N]` grid:
/// `weights` `[S·T, H, N, N]` (query agent, key agent), `value_norms` `[S·T, H, N]`.
pub type SpatialTrace<T> = nn::AttentionTrace<T>;

/// `[M, 1, T_pred, 2]`: `v·dt·(t+1)` from each decoded agent's base velocity `v`
/// ([`ModelInput::base_velocity`], `[M, 2]`: its last observed local velocity unless
/// `model.velocity_steps` averages more steps).
pub(crate) fn constant_velocity_base<T: Float>(
    velocity: &Tensor<T>,
    pred: usize,
    dt: f64,
) -> Tensor<T> {
    let m = velocity.shape()[0];
    let vd = velocity.data();
    Tensor::from_fn(&[m, 1, pred, 2], |f| {
        let (mi, ti, c) = (f / (pred * 2), f / 2 % pred, f % 2);
        vd[mi * 2 + c] * T::from_f64(dt * (ti + 1) as f64)
    })
}

/// `[M, 1, 1, 1]`: each decoded agent's speed `σ_i` (`model.residual_unit`: its mean observed
/// speed, or its constant-velocity base's), at least [`MIN_SCALE_SPEED`]: the unit of its
/// residuals under `model.speed_residuals`.
pub(crate) fn residual_units<T: Float>(cfg: &ModelConfig, input: &ModelInput<T>) -> Tensor<T> {
    let (t, ld, vd) = (input.obs, input.local.data(), input.base_velocity.data());
    Tensor::from_fn(&[input.real.len(), 1, 1, 1], |mi| {
        let speed = match cfg.residual_unit {
            ResidualUnit::MeanSpeed => {
                let slot = input.real[mi];
                let states = &ld[slot * t * STATE_DIM..(slot + 1) * t * STATE_DIM];
                observed_speed(states, &input.obs_mask[slot * t..(slot + 1) * t])
            }
            ResidualUnit::BaseSpeed => vd[mi * 2].to_f64().hypot(vd[mi * 2 + 1].to_f64()),
        };
        T::from_f64(speed.max(MIN_SCALE_SPEED))
    })
}

/// The decoded paths `[M, K, T_pred, 2]` from a network's residuals: in units of each
/// agent's speed under `model.speed_residuals`, then added to the configured base (the
/// constant-velocity extrapolation of each agent's [`ModelInput::base_velocity`]). Both
/// networks end this way.
pub(crate) fn on_trajectory_base<T: Float>(
    cfg: &ModelConfig,
    p: &Binding<T>,
    input: &ModelInput<T>,
    residuals: Var<T>,
) -> Var<T> {
    let mut traj = residuals;
    if cfg.speed_residuals {
        traj = traj.mul(&p.constant(residual_units(cfg, input)));
    }
    if cfg.trajectory_base == TrajectoryBase::ConstantVelocity {
        let base = constant_velocity_base(&input.base_velocity, cfg.pred, cfg.dt);
        traj = traj.add(&p.constant(base));
    }
    traj
}

/// `[M, K, T_pred, 2]`: each decoded agent's trajectory base plus every anchor (`a`,
/// `[1, K, T_pred, 2]`), in its frame's units; with `units` (`[M, 1, 1, 1]`, the agents'
/// [`residual_units`] under `model.speed_anchors`) each anchor times the agent's unit.
fn anchored_base<T: Float>(
    cfg: &ModelConfig,
    input: &ModelInput<T>,
    a: &Tensor<T>,
    units: Option<&Tensor<T>>,
) -> Tensor<T> {
    let (m, k, pred) = (input.real_agents(), cfg.k, cfg.pred);
    let base = match cfg.trajectory_base {
        TrajectoryBase::ConstantVelocity => {
            constant_velocity_base(&input.base_velocity, pred, cfg.dt)
        }
        TrajectoryBase::LastPosition => Tensor::zeros(&[m, 1, pred, 2]),
    };
    let (bd, ad) = (base.data(), a.data());
    Tensor::from_fn(&[m, k, pred, 2], |f| {
        let (mi, rest) = (f / (k * pred * 2), f % (pred * 2));
        let unit = units.map_or(T::from_f64(1.0), |u| u.data()[mi]);
        bd[mi * pred * 2 + rest] + ad[f % (k * pred * 2)] * unit
    })
}

/// The network's layers (parameters live in the `ParamStore` they were built into).
#[derive(Clone, Debug)]
pub struct RankFormer {
    config: ModelConfig,
    net: Network,
    /// `decoder.anchors` (`[K, 2·T_pred]`) when the modes are anchored.
    anchors: Option<ParamId>,
}

/// The layers of the configured architecture.
#[derive(Clone, Debug)]
enum Network {
    Transformer(Box<Transformer>),
    OwnMlp(OwnMlp),
}

impl RankFormer {
    /// Builds the network, its parameters drawn from `rng` into `store`.
    pub fn new<T: Float, R: Rng + ?Sized>(
        store: &mut ParamStore<T>,
        config: &ModelConfig,
        rng: &mut R,
    ) -> Self {
        let net = match config.architecture {
            Architecture::Rankformer => {
                Network::Transformer(Box::new(Transformer::new(store, config, rng)))
            }
            Architecture::OwnMlp => Network::OwnMlp(OwnMlp::new(store, config, rng)),
        };
        // Zeros until training sets them from the data (`anchors::kmeans`) and then frozen
        // (the trainer never steps them); a checkpoint holds them.
        let anchors = config.anchors.on().then(|| {
            store.add(
                ANCHORS_PARAM,
                Tensor::zeros(&[config.k, 2 * config.pred]),
                false,
            )
        });
        Self {
            config: config.clone(),
            net,
            anchors,
        }
    }

    /// The anchors' parameter, when the modes are anchored.
    pub fn anchors(&self) -> Option<ParamId> {
        self.anchors
    }

    /// The configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Switches mirror averaging at inference (`model.mirror_average`) on or off; the weights
    /// do not depend on it.
    pub fn set_mirror_average(&mut self, on: bool) {
        self.config.mirror_average = on;
    }

    /// Runs the network on a batch.
    ///
    /// The encoder and the ranker's context run on the `R` real agents only (packed rows
    /// `[R, T, d]`); spatial attention lays them out on a padded `[S·T, N]` grid just for the
    /// attention core. The decoder and ranker run on the `M` decoded agents.
    ///
    /// # Panics
    /// If the batch's observed frames differ from the configuration's.
    #[track_caller]
    pub fn forward<T: Float>(&self, p: &Binding<T>, input: &ModelInput<T>) -> ModelOutput<T> {
        self.forward_traced(p, input, None).0
    }

    /// [`forward`](Self::forward), also returning the attention probabilities and value norms
    /// of one spatial layer (`None` when the model has no spatial attention or `layer` is
    /// `None`).
    ///
    /// # Panics
    /// As `forward`; also if `layer` names an encoder layer the model does not have.
    #[track_caller]
    pub fn forward_traced<T: Float>(
        &self,
        p: &Binding<T>,
        input: &ModelInput<T>,
        layer: Option<SpatialLayer>,
    ) -> (ModelOutput<T>, Option<SpatialTrace<T>>) {
        let cfg = &self.config;
        if let Some(SpatialLayer::Encoder(l)) = layer {
            assert!(
                l < cfg.enc_layers,
                "RankFormer: encoder spatial layer {l} of {}",
                cfg.enc_layers
            );
        }
        assert_eq!(
            input.obs, cfg.obs,
            "RankFormer: batch has {} observed frames, the model {}",
            input.obs, cfg.obs
        );
        let (mut out, trace) = match &self.net {
            Network::Transformer(net) => net.forward_traced(cfg, p, input, layer),
            Network::OwnMlp(net) => (net.forward(cfg, p, input), None),
        };
        let m = input.real_agents();
        if let Some(id) = self.anchors {
            // A parameter (its gradient is the loss's), that training keeps frozen.
            let a = p.var(id).reshape(&[1, cfg.k, cfg.pred, 2]);
            let units = cfg.speed_anchors.then(|| residual_units(cfg, input));
            if cfg.anchors == Anchors::KmeansAssigned {
                out.winner_paths = Some(anchored_base(cfg, input, a.value(), units.as_ref()));
            }
            let offsets = match units {
                Some(u) => a.mul(&p.constant(u)),
                None => a,
            };
            out.traj = out.traj.add(&offsets);
        }
        if cfg.agent_frame == AgentFrame::HeadingSpeed {
            // Displacements come out in units of each agent's speed σ_i; back to the data's.
            let units = Tensor::from_fn(&[m, 1, 1, 1], |mi| {
                T::from_f64(input.frame_scale[input.real[mi]])
            });
            out.traj = out.traj.mul(&p.constant(units.clone()));
            if let Some(w) = &mut out.winner_paths {
                let per = cfg.k * cfg.pred * 2;
                for (f, v) in w.data_mut().iter_mut().enumerate() {
                    *v *= units.data()[f / per];
                }
            }
        }
        (out, trace)
    }
}
