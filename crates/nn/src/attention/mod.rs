//! Scaled dot-product attention `softmax(Q Kᵀ/√d + B, mask) V` on the layout the
//! projections write: queries `[batch, Lq, heads · d_head]` and keys with values `[batch, Lk,
//! 2 · heads · d_head]` (each token's keys for every head, then its values), output `[batch,
//! Lq, heads · d_head]`. An optional additive bias broadcastable to `[batch, heads, Lq, Lk]`
//! (the paper's `B^(h)` and `C^(h)`) and an optional boolean mask of the same broadcast shape
//! (`true` = excluded). A query whose keys are all excluded gets a zero output and passes no
//! gradient.
//!
//! Two implementations compute the same function: [`fused`], the hand-written kernel used
//! for training, and [`composed`], built from engine primitives and kept as the reference.

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
pub mod composed;
pub mod fused;
mod pair;
#[cfg(target_arch = "x86_64")]
mod pair_avx2;
mod path;
mod prefetch;
mod rows;
mod small;

pub use path::{KERNELS_ENV, KernelChoice, kernel_description, kernel_setting};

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
    /// `[batch, Lq, heads · d_head]` (after a layer's output projection, `[N, L, d]`).
    pub out: Var<T>,
    /// The attention probabilities `[batch, heads, Lq, Lk]` when requested.
    pub weights: Option<Tensor<T>>,
}

/// Runs the attention core with the chosen kernel on `q` `[batch, Lq, heads · d_head]` and
/// `kv` `[batch, Lk, 2 · heads · d_head]`; the output is `[batch, Lq, heads · d_head]`.
///
/// # Panics
/// If `q` or `kv` is not rank 3 with matching batch and a width divisible into `heads` heads
/// (twice for `kv`), or the bias or mask does not broadcast to `[batch, heads, Lq, Lk]`.
#[track_caller]
pub fn attention<T: Float>(
    kernel: AttentionKernel,
    q: &Var<T>,
    kv: &Var<T>,
    heads: usize,
    bias: Option<&Var<T>>,
    mask: Option<&Tensor<bool>>,
    return_weights: bool,
) -> AttentionOutput<T> {
    match kernel {
        AttentionKernel::Fused => fused::attention(q, kv, heads, bias, mask, return_weights),
        AttentionKernel::Composed => composed::attention(q, kv, heads, bias, mask, return_weights),
    }
}

/// The `(batch, heads, Lq, Lk, d_head)` of an attention call on `q` and `kv` with `heads`
/// heads, after checking every shape; `op` names the caller in the panic message.
#[track_caller]
pub(crate) fn check_shapes<T: Float>(
    op: &str,
    q: &Var<T>,
    kv: &Var<T>,
    heads: usize,
    bias: Option<&Var<T>>,
    mask: Option<&Tensor<bool>>,
) -> [usize; 5] {
    let (qs, ks) = (q.shape(), kv.shape());
    assert!(
        qs.len() == 3
            && ks.len() == 3
            && qs[0] == ks[0]
            && heads > 0
            && qs[2] > 0
            && qs[2] % heads == 0
            && ks[2] == 2 * qs[2],
        "{op}: q {qs:?} must be [batch, Lq, heads·d_head] and kv {ks:?} \
         [batch, Lk, 2·heads·d_head] with {heads} heads"
    );
    check_bias_and_mask(op, bias, mask, [qs[0], heads, qs[1], ks[1]]);
    [qs[0], heads, qs[1], ks[1], qs[2] / heads]
}

/// Checks that the bias and the mask broadcast to `full` (`[batch, heads, Lq, Lk]`); `op`
/// names the caller in the panic message.
#[track_caller]
fn check_bias_and_mask<T: Float>(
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
