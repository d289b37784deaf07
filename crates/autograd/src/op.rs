//! Every node kind the tape records, with exactly what its backward rule needs.

use std::sync::Arc;

use crate::element::Float;
use crate::kernels::layer_norm::LayerNormSaved;
use crate::tensor::Tensor;

/// A differentiable op defined outside the engine (fused kernels in `nn`, for example).
///
/// The op keeps whatever its backward rule needs; the engine hands it the gradient of its
/// output and which operands need a gradient.
pub trait CustomOp<T: Float> {
    /// A short name for error messages.
    fn name(&self) -> &str;
    /// The gradient with respect to each operand, in operand order (`None` where `needs` is
    /// false or the operand gets no gradient). Shapes must equal the operands' shapes.
    fn backward(&self, grad_output: &Tensor<T>, needs: &[bool]) -> Vec<Option<Tensor<T>>>;
}

/// A recorded node. Operand order matches the `inputs` of the node.
pub(crate) enum Op<T: Float> {
    /// A value gradients flow to.
    Leaf,
    Add {
        a_shape: Vec<usize>,
        b_shape: Vec<usize>,
    },
    Sub {
        a_shape: Vec<usize>,
        b_shape: Vec<usize>,
    },
    Mul {
        a: Tensor<T>,
        b: Tensor<T>,
    },
    Div {
        a: Tensor<T>,
        b: Tensor<T>,
    },
    Neg,
    AddScalar,
    MulScalar(T),
    Exp {
        out: Tensor<T>,
    },
    Log {
        x: Tensor<T>,
    },
    Sqrt {
        out: Tensor<T>,
    },
    Powf {
        x: Tensor<T>,
        p: T,
    },
    Abs {
        x: Tensor<T>,
    },
    Relu {
        x: Tensor<T>,
    },
    Gelu {
        x: Tensor<T>,
    },
    Tanh {
        out: Tensor<T>,
    },
    Sigmoid {
        out: Tensor<T>,
    },
    MatMul {
        a: Tensor<T>,
        b: Tensor<T>,
        ta: bool,
        tb: bool,
    },
    /// `x Wᵀ + b` (operands x, W, b), rectified when `relu_out` holds the output.
    Linear {
        x: Tensor<T>,
        w: Tensor<T>,
        relu_out: Option<Tensor<T>>,
    },
    /// Sum over `axes`; `in_shape` is the operand's shape, `keep_shape` the keepdim shape.
    Sum {
        in_shape: Vec<usize>,
        keep_shape: Vec<usize>,
    },
    /// Mean over axes: a sum scaled by `1/count`.
    Mean {
        in_shape: Vec<usize>,
        keep_shape: Vec<usize>,
        count: usize,
    },
    /// Max or min over axes; `arg` is the flat input index that won for each output.
    Extremum {
        in_shape: Vec<usize>,
        arg: Vec<usize>,
    },
    Reshape {
        in_shape: Vec<usize>,
    },
    Permute {
        perm: Vec<usize>,
    },
    Narrow {
        axis: usize,
        start: usize,
        full: usize,
    },
    Concat {
        axis: usize,
        sizes: Vec<usize>,
    },
    BroadcastTo {
        in_shape: Vec<usize>,
    },
    IndexSelect {
        axis: usize,
        indices: Arc<Vec<usize>>,
        len: usize,
    },
    Gather {
        axis: usize,
        index: Tensor<usize>,
        in_shape: Vec<usize>,
    },
    /// `cond ? a : b` with broadcasting.
    Where {
        cond: Tensor<bool>,
        a_shape: Vec<usize>,
        b_shape: Vec<usize>,
    },
    Softmax {
        axis: usize,
        out: Tensor<T>,
    },
    LogSoftmax {
        axis: usize,
        x: Tensor<T>,
        out: Tensor<T>,
    },
    /// Operands: x, gamma, beta.
    LayerNorm {
        saved: LayerNormSaved<T>,
        gamma: Tensor<T>,
    },
    Cumsum {
        axis: usize,
    },
    /// Mean squared error; operands: prediction, target.
    Mse {
        diff: Tensor<T>,
    },
    /// Mean over rows of `−Σ q log softmax(z)`; operand: logits. `probs` is `softmax(z)`.
    SoftCrossEntropy {
        probs: Tensor<T>,
        target: Tensor<T>,
        axis: usize,
        rows: usize,
    },
    Custom(Box<dyn CustomOp<T>>),
}
