//! Attention from engine primitives: the reference the fused kernel is tested against.

use autograd::{Float, Tensor, Var};

use super::{AttentionOutput, check_shapes};

/// `softmax(Q Kᵀ/√d + B, mask) V` with reshape and permute (heads split out of `q` and `kv`),
/// matmul, add, masked_fill, softmax, matmul, and the heads merged back: the same layouts in
/// and out as [`super::fused::attention`].
///
/// # Panics
/// As [`super::attention`].
#[track_caller]
pub fn attention<T: Float>(
    q: &Var<T>,
    kv: &Var<T>,
    heads: usize,
    bias: Option<&Var<T>>,
    mask: Option<&Tensor<bool>>,
    return_weights: bool,
) -> AttentionOutput<T> {
    let [n, h, lq, lk, dh] = check_shapes("composed::attention", q, kv, heads, bias, mask);
    let q = q.reshape(&[n, lq, h, dh]).permute(&[0, 2, 1, 3]);
    let kv = kv.reshape(&[n, lk, 2, h, dh]).permute(&[2, 0, 3, 1, 4]);
    let k = kv.narrow(0, 0, 1).reshape(&[n, h, lk, dh]);
    let v = kv.narrow(0, 1, 1).reshape(&[n, h, lk, dh]);
    let scale = T::ONE / T::from_usize(dh).sqrt();
    let mut scores = q.matmul_t(&k, false, true).mul_scalar(scale);
    if let Some(b) = bias {
        scores = scores.add(b);
    }
    if let Some(m) = mask {
        scores = scores.masked_fill(m, T::NEG_INFINITY);
    }
    let probs = scores.softmax(-1);
    AttentionOutput {
        out: probs
            .matmul(&v)
            .permute(&[0, 2, 1, 3])
            .reshape(&[n, lq, h * dh]),
        weights: return_weights.then(|| probs.value().clone()),
    }
}
