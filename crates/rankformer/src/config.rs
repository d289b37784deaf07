//! The model configuration (the reference config is the default).

use nn::{Activation, AttentionKernel};
use serde::{Deserialize, Serialize};

/// Sizes and switches of a RankFormer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Model width `d`.
    pub d_model: usize,
    /// Attention heads `H`.
    pub heads: usize,
    /// Feed-forward hidden width.
    pub ffn: usize,
    /// Encoder layers `L_enc` (each a temporal and, with `spatial`, a spatial block).
    pub enc_layers: usize,
    /// Decoder layers `L_dec`.
    pub dec_layers: usize,
    /// Modes `K`.
    pub k: usize,
    /// Hidden width of the relative-bias MLPs (`7 → hidden → H` and `d → hidden → H`).
    pub bias_hidden: usize,
    /// Observed frames `T_hist`.
    pub obs: usize,
    /// Predicted frames `T_pred`.
    pub pred: usize,
    /// Spatial (inter-agent) attention in the encoder and the ranker (the paper's ablation
    /// switch).
    pub spatial: bool,
    /// Feed-forward nonlinearity.
    pub activation: Activation,
    /// Attention implementation.
    pub kernel: AttentionKernel,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            d_model: 64,
            heads: 4,
            ffn: 256,
            enc_layers: 2,
            dec_layers: 2,
            k: 6,
            bias_hidden: 32,
            obs: 8,
            pred: 12,
            spatial: true,
            activation: Activation::Relu,
            kernel: AttentionKernel::Fused,
        }
    }
}
