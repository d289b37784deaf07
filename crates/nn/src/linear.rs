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

    /// Applies the layer to `x` of shape `[.., in]`: every leading dimension is folded into
    /// the rows of one GEMM.
    ///
    /// # Panics
    /// If the last dimension of `x` is not the input width.
    #[track_caller]
    pub fn forward<T: Float>(&self, p: &Binding<T>, x: &Var<T>) -> Var<T> {
        let shape = x.shape().to_vec();
        assert_eq!(
            shape.last(),
            Some(&self.inputs),
            "Linear: input {shape:?} does not end in {}",
            self.inputs
        );
        let rows = x.value().numel() / self.inputs.max(1);
        let x = x.reshape(&[rows, self.inputs]);
        let y = match self.bias {
            Some(b) => x.linear(p.var(self.weight), p.var(b)),
            None => x.matmul_t(p.var(self.weight), false, true),
        };
        let mut out_shape = shape;
        *out_shape.last_mut().unwrap() = self.outputs;
        y.reshape(&out_shape)
    }
}
