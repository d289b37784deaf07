//! Multi-layer perceptrons: the configurable MLP and the Transformer feed-forward network.

use autograd::{Float, Var};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::init::Init;
use crate::linear::Linear;
use crate::params::{Binding, ParamStore};

/// Nonlinearity between the layers of an MLP.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// `max(x, 0)`.
    Relu,
    /// Exact GELU.
    Gelu,
    /// Hyperbolic tangent.
    Tanh,
}

impl Activation {
    /// Applies the nonlinearity.
    pub fn apply<T: Float>(self, x: &Var<T>) -> Var<T> {
        match self {
            Activation::Relu => x.relu(),
            Activation::Gelu => x.gelu(),
            Activation::Tanh => x.tanh(),
        }
    }
}

/// Linear layers of the given widths with an activation between them (none after the last),
/// named `{name}.0`, `{name}.2`, ... as the layers of a PyTorch `nn.Sequential` of
/// `Linear, act, Linear, ...`.
#[derive(Clone, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
    activation: Activation,
}

impl Mlp {
    /// Creates an MLP with widths `dims[0] → dims[1] → … → dims[last]`.
    ///
    /// # Panics
    /// If fewer than two widths are given.
    #[track_caller]
    pub fn new<T: Float, R: Rng + ?Sized>(
        store: &mut ParamStore<T>,
        name: &str,
        dims: &[usize],
        activation: Activation,
        rng: &mut R,
    ) -> Self {
        assert!(
            dims.len() >= 2,
            "Mlp: needs at least input and output widths, got {dims:?}"
        );
        let init = match activation {
            Activation::Relu | Activation::Gelu => Init::KaimingUniform,
            Activation::Tanh => Init::XavierUniform { gain: 1.0 },
        };
        let last = dims.len() - 2;
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(i, w)| {
                // The output layer is initialised for a linear output.
                let init = if i == last {
                    Init::XavierUniform { gain: 1.0 }
                } else {
                    init
                };
                Linear::new(
                    store,
                    &format!("{name}.{}", 2 * i),
                    w[0],
                    w[1],
                    true,
                    init,
                    rng,
                )
            })
            .collect();
        Self { layers, activation }
    }

    /// Applies the MLP over the last axis.
    pub fn forward<T: Float>(&self, p: &Binding<T>, x: &Var<T>) -> Var<T> {
        if let ([first, second], Activation::Relu) = (&self.layers[..], self.activation)
            && let ((w1, Some(b1)), (w2, Some(b2))) = (first.bound(p), second.bound(p))
            && x.shape().last() == Some(&first.inputs())
        {
            // Two layers with biases: one op (fused without a tape, the same bits).
            let mut shape = x.shape().to_vec();
            let rows = x.value().numel() / first.inputs().max(1);
            let y = x
                .reshape(&[rows, first.inputs()])
                .linear_relu_linear((w1, b1), (w2, b2));
            *shape.last_mut().expect("a last axis") = second.outputs();
            return y.reshape(&shape);
        }
        let mut h = x.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            let hidden = i + 1 < self.layers.len();
            h = match self.activation {
                // ReLU applied in the same pass as the layer's product and bias.
                Activation::Relu if hidden => layer.forward_relu(p, &h),
                _ if hidden => self.activation.apply(&layer.forward(p, &h)),
                _ => layer.forward(p, &h),
            };
        }
        h
    }
}

/// The Transformer position-wise feed-forward network `Linear(d → ffn) → act → Linear(ffn → d)`.
pub type FeedForward = Mlp;

/// Creates the feed-forward network of a Transformer block.
pub fn feed_forward<T: Float, R: Rng + ?Sized>(
    store: &mut ParamStore<T>,
    name: &str,
    dim: usize,
    hidden: usize,
    activation: Activation,
    rng: &mut R,
) -> FeedForward {
    Mlp::new(store, name, &[dim, hidden, dim], activation, rng)
}
