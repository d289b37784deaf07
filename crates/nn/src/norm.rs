//! Layer normalisation with a learnable gain and bias.

use autograd::{Float, Tensor, Var};

use crate::params::{Binding, ParamId, ParamStore};

/// LayerNorm over the last axis (`{name}.weight` = γ, ones; `{name}.bias` = β, zeros; eps 1e-5
/// as PyTorch). Neither is weight-decayed.
#[derive(Clone, Debug)]
pub struct LayerNorm {
    gamma: ParamId,
    beta: ParamId,
    eps: f64,
}

impl LayerNorm {
    /// Creates the layer for width `dim`.
    pub fn new<T: Float>(store: &mut ParamStore<T>, name: &str, dim: usize) -> Self {
        Self {
            gamma: store.add(format!("{name}.weight"), Tensor::ones(&[dim]), false),
            beta: store.add(format!("{name}.bias"), Tensor::zeros(&[dim]), false),
            eps: 1e-5,
        }
    }

    /// Normalises `x` over its last axis.
    ///
    /// # Panics
    /// If the last dimension is not the layer's width.
    #[track_caller]
    pub fn forward<T: Float>(&self, p: &Binding<T>, x: &Var<T>) -> Var<T> {
        x.layer_norm(p.var(self.gamma), p.var(self.beta), T::from_f64(self.eps))
    }
}
