//! The decoder head that turns each mode's decoder features into its path: one MLP for every
//! mode, or (`model.mode_heads`) a shared hidden layer and an output layer per mode.

use autograd::{Float, Var};
use nn::{Binding, GroupedLinear, Init, Linear, Mlp, ParamStore};
use rand::Rng;

use crate::config::ModelConfig;

/// The decoder head.
#[derive(Clone, Debug)]
pub(super) enum Head {
    /// One MLP for every token (`decoder.head`).
    Shared(Mlp),
    /// Per-mode output slots.
    PerMode(PerModeHead),
}

/// `d → ffn` shared (`decoder.head.0`, ReLU), then `ffn → 2·T_pred` per mode
/// (`decoder.head.2`: weight `[K, 2·T_pred, ffn]`; `2·r` under `model.residual_basis`), the names of the shared MLP's layers.
#[derive(Clone, Debug)]
pub(super) struct PerModeHead {
    hidden: Linear,
    out: GroupedLinear,
}

impl PerModeHead {
    /// Builds both layers into `store`, initialised as the shared head's layers are.
    pub(super) fn new<T: Float, R: Rng + ?Sized>(
        store: &mut ParamStore<T>,
        config: &ModelConfig,
        rng: &mut R,
    ) -> Self {
        let (d, f, out) = (config.d_model, config.ffn, config.residual_width());
        let hidden = Linear::new(
            store,
            "decoder.head.0",
            d,
            f,
            true,
            Init::KaimingUniform,
            rng,
        );
        let gain = Init::XavierUniform { gain: 1.0 };
        Self {
            hidden,
            out: GroupedLinear::new(store, "decoder.head.2", config.k, f, out, gain, rng),
        }
    }
}

impl Head {
    /// Each token's output: `y` `[.., d]` to `[.., out]`. The per-mode head needs `y`
    /// `[M, K, d]` (one token per mode).
    pub(super) fn forward<T: Float>(&self, p: &Binding<T>, y: &Var<T>) -> Var<T> {
        match self {
            Head::Shared(mlp) => mlp.forward(p, y),
            Head::PerMode(h) => h.out.forward(p, &h.hidden.forward_relu(p, y)),
        }
    }
}
