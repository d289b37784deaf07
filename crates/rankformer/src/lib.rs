//! The RankFormer "propose-then-select" trajectory predictor.
//!
//! - [`ModelConfig`]: sizes and ablation switches (the reference config is the default).
//! - [`ModelInput`]: a `trajdata` batch as tensors.
//! - [`RankFormer`]: encoder (temporal and spatial attention with the relative-motion bias
//!   `b_ij = MLP(Δs_ij)`), trajectory decoder (K learnable intentions), path ranker
//!   (inter-modal attention with `c_kl = MLP(e_k − e_l)`).
//! - [`rankformer_loss`]: hard winner-takes-all with ε-greedy mixing.
//!
//! - [`predictor::Predictor`]: load a model once, predict from plain observed tracks.
//! - [`shipped`]: the trained models in the repository's `models/`, by name.
//! - [`predict`]: predictions and metrics over windows.
//! - [`train`]: the seeded, resumable training loop, checkpoints and run directories.

pub mod anchors;
pub mod bench;
mod config;
pub mod diversity;
pub mod explain;
mod input;
mod loss;
pub mod manoeuvre;
pub mod memory;
pub mod mirror_average;
mod model;
mod neighbours;
mod own_mlp;
pub mod peak_memory;
pub mod predict;
pub mod predictor;
pub mod shipped;
pub mod train;

pub use config::{
    Architecture, DecoderKind, DecoderQuery, MAX_MODES, MAX_PARAMETERS, ModelConfig, ResidualUnit,
    TrajectoryBase,
};
pub use input::{
    AgentFrame, Decode, MIN_ALIGN_SPEED, MIN_SCALE_SPEED, ModelInput, observed_speed,
    observed_velocity,
};
pub use loss::{
    DistanceSpec, Loss, Mixing, TrajDistance, nearest_count, rankformer_loss,
    rankformer_loss_balanced,
};
pub use model::{ModelOutput, RankFormer, SpatialLayer, SpatialTrace};
