//! Fully connected layer.

use autograd::{Float, Tensor, Var};
use rand::Rng;

use crate::init::Init;
use crate::params::{Binding, ParamId, ParamStore};

/// `y = x Wᵀ + b` over the last axis, with `W` stored `[out, in]` as in PyTorch (so the
/// safetensors files load into `torch.nn.Linear` as they are).
#[derive(Clone, Debug)]
pub struct Linear {
    weight: ParamId,
    bias: Option<ParamId>,
    inputs: usize,
    outputs: usize,
}

impl Linear {
    /// Creates `{name}.weight` (`[out, in]`, drawn with `init`) and, if `bias`,
    /// `{name}.bias` (zeros).
    pub fn new<T: Float, R: Rng + ?Sized>(
        store: &mut ParamStore<T>,
        name: &str,
        inputs: usize,
        outputs: usize,
        bias: bool,
        init: Init,
        rng: &mut R,
    ) -> Self {
        let weight = store.add(
            format!("{name}.weight"),
            init.sample(&[outputs, inputs], rng),
            true,
        );
        let bias =
            bias.then(|| store.add(format!("{name}.bias"), Tensor::zeros(&[outputs]), false));
        Self {
            weight,
            bias,
            inputs,
            outputs,
        }
    }

    /// Input width.
    pub fn inputs(&self) -> usize {
        self.inputs
    }

    /// Output width.
    pub fn outputs(&self) -> usize {
        self.outputs
    }

    /// The weight `[out, in]` and the bias `[out]` (if any) bound in `p`.
    pub(crate) fn bound<'p, T: Float>(
        &self,
        p: &'p Binding<T>,
    ) -> (&'p Var<T>, Option<&'p Var<T>>) {
        (p.var(self.weight), self.bias.map(|b| p.var(b)))
    }

    /// Applies the layer to `x` of shape `[.., in]`: every leading dimension is folded into
    /// the rows of one GEMM.
    ///
    /// # Panics
    /// If the last dimension of `x` is not the input width.
    #[track_caller]
    pub fn forward<T: Float>(&self, p: &Binding<T>, x: &Var<T>) -> Var<T> {
        self.forward_with(p, x, false)
    }

    /// `max(x Wᵀ + b, 0)` in one pass over the output (one engine op with a bias).
    ///
    /// # Panics
    /// As [`Linear::forward`].
    #[track_caller]
    pub fn forward_relu<T: Float>(&self, p: &Binding<T>, x: &Var<T>) -> Var<T> {
        self.forward_with(p, x, true)
    }

    #[track_caller]
    fn forward_with<T: Float>(&self, p: &Binding<T>, x: &Var<T>, relu: bool) -> Var<T> {
        let shape = x.shape().to_vec();
        assert_eq!(
            shape.last(),
            Some(&self.inputs),
            "Linear: input {shape:?} does not end in {}",
            self.inputs
        );
        let rows = x.value().numel() / self.inputs.max(1);
        let x = x.reshape(&[rows, self.inputs]);
        let w = p.var(self.weight);
        let y = match (self.bias, relu) {
            (Some(b), false) => x.linear(w, p.var(b)),
            (Some(b), true) => x.linear_relu(w, p.var(b)),
            (None, false) => x.matmul_t(w, false, true),
            (None, true) => x.matmul_t(w, false, true).relu(),
        };
        let mut out_shape = shape;
        *out_shape.last_mut().unwrap() = self.outputs;
        y.reshape(&out_shape)
    }
}
