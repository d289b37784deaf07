//! Attention from engine primitives: the reference the fused kernel is tested against.

use autograd::{Float, Tensor, Var};

use super::{AttentionOutput, check_shapes};

/// `softmax(Q Kᵀ/√d + B, mask) V` with matmul, add, masked_fill, softmax and matmul.
///
/// # Panics
/// As [`super::attention`].
#[track_caller]
pub fn attention<T: Float>(
    q: &Var<T>,
    k: &Var<T>,
    v: &Var<T>,
    bias: Option<&Var<T>>,
    mask: Option<&Tensor<bool>>,
    return_weights: bool,
) -> AttentionOutput<T> {
    let [_, _, _, _, dh] = check_shapes(q, k, v, bias, mask);
    let scale = T::ONE / T::from_usize(dh).sqrt();
    let mut scores = q.matmul_t(k, false, true).mul_scalar(scale);
    if let Some(b) = bias {
        scores = scores.add(b);
    }
    if let Some(m) = mask {
        scores = scores.masked_fill(m, T::NEG_INFINITY);
    }
    let probs = scores.softmax(-1);
    AttentionOutput {
        out: probs.matmul(v),
        weights: return_weights.then(|| probs.value().clone()),
    }
}
