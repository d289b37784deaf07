//! Scaled dot-product attention `softmax(Q Kᵀ/√d + B, mask) V` on `[batch, heads, L, d_head]`
//! tensors, with an optional additive bias broadcastable to `[batch, heads, Lq, Lk]` (the
//! paper's `B^(h)` and `C^(h)`) and an optional boolean mask of the same broadcast shape
//! (`true` = excluded). A query whose keys are all excluded gets a zero output and passes no
//! gradient.
//!
//! Two implementations compute the same function: [`fused`], the hand-written kernel used
//! for training, and [`composed`], built from engine primitives and kept as the reference.

#[cfg(target_arch = "x86_64")]
mod avx512;
pub mod composed;
pub mod fused;
mod pair;
mod path;
mod rows;
mod small;

pub use path::{KERNELS_ENV, kernel_description, kernel_setting};

use autograd::{Float, Tensor, Var};
use serde::{Deserialize, Serialize};

/// Which implementation of the attention core to run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AttentionKernel {
    /// The fused kernel with a hand-written backward.
    #[default]
    Fused,
    /// Engine primitives (matmul, softmax, matmul), the reference.
    Composed,
}

/// The attention core's result.
pub struct AttentionOutput<T: Float> {
    /// `[batch, heads, Lq, d_head]`.
    pub out: Var<T>,
    /// The attention probabilities `[batch, heads, Lq, Lk]` when requested.
    pub weights: Option<Tensor<T>>,
}

/// Runs the attention core with the chosen kernel.
///
/// # Panics
/// If `q`, `k`, `v` are not rank 4 with matching batch, heads and widths, or the bias or
/// mask does not broadcast to `[batch, heads, Lq, Lk]`.
#[track_caller]
pub fn attention<T: Float>(
    kernel: AttentionKernel,
    q: &Var<T>,
    k: &Var<T>,
    v: &Var<T>,
    bias: Option<&Var<T>>,
    mask: Option<&Tensor<bool>>,
    return_weights: bool,
) -> AttentionOutput<T> {
    match kernel {
        AttentionKernel::Fused => fused::attention(q, k, v, bias, mask, return_weights),
        AttentionKernel::Composed => composed::attention(q, k, v, bias, mask, return_weights),
    }
}

/// The `(batch, heads, Lq, Lk, d_head)` of an attention call, after checking every shape.
#[track_caller]
pub(crate) fn check_shapes<T: Float>(
    q: &Var<T>,
    k: &Var<T>,
    v: &Var<T>,
    bias: Option<&Var<T>>,
    mask: Option<&Tensor<bool>>,
) -> [usize; 5] {
    let (qs, ks, vs) = (q.shape(), k.shape(), v.shape());
    assert!(
        qs.len() == 4 && ks.len() == 4 && vs.len() == 4,
        "attention: q {qs:?}, k {ks:?} and v {vs:?} must be [batch, heads, L, d_head]"
    );
    assert!(
        ks == vs && qs[0] == ks[0] && qs[1] == ks[1] && qs[3] == ks[3],
        "attention: q {qs:?}, k {ks:?} and v {vs:?} disagree"
    );
    assert!(qs[3] > 0, "attention: head width of q {qs:?} is zero");
    check_bias_and_mask("attention", bias, mask, [qs[0], qs[1], qs[2], ks[2]]);
    [qs[0], qs[1], qs[2], ks[2], qs[3]]
}

/// Checks that the bias and the mask broadcast to `full` (`[batch, heads, Lq, Lk]`); `op`
/// names the caller in the panic message.
#[track_caller]
pub(crate) fn check_bias_and_mask<T: Float>(
    op: &str,
    bias: Option<&Var<T>>,
    mask: Option<&Tensor<bool>>,
    full: [usize; 4],
) {
    if let Some(b) = bias {
        assert!(
            autograd::shape::broadcasts_to(b.shape(), &full),
            "{op}: bias {:?} does not broadcast to {full:?}",
            b.shape()
        );
    }
    if let Some(m) = mask {
        assert!(
            autograd::shape::broadcasts_to(m.shape(), &full),
            "{op}: mask {:?} does not broadcast to {full:?}",
            m.shape()
        );
    }
}
