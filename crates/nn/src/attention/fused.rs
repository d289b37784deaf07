//! The fused attention kernel and its hand-written backward, in two layouts:
//!
//! - [`attention`]: `q`, `k`, `v` with the heads split out, `[batch, heads, L, d_head]`;
//! - [`attention_packed`]: `q` `[batch, Lq, heads · d_head]` and `kv` `[batch, Lk, 2 · heads ·
//!   d_head]` exactly as the projections write them, output `[batch, Lq, heads · d_head]`
//!   ready for the output projection: no head split or merge copies in either direction.
//!
//! What one (batch, head) pair computes is in [`super::pair`]. Work is spread over the rayon
//! pool with one scratch per thread — by pair in the split layout, by batch item (its heads
//! in turn) in the packed one, so every work item writes only its own slices and results do
//! not depend on the thread count. Both layouts do the same arithmetic in the same order.

use autograd::kernels::output::Output;
use autograd::kernels::reduce::sum_to_shape;
use autograd::{CustomOp, Float, Tensor, Var};
use rayon::prelude::*;

use super::pair::{Broadcast, PairGrads, PairScratch, Place, Problem, backward_pair, forward_pair};
use super::{AttentionOutput, check_bias_and_mask, check_shapes};

/// One scratch per rayon thread, allocated once per call (not once per work item: rayon
/// splits work into many more items than threads, and fresh buffers cost page faults).
struct ScratchPool<T> {
    slots: Vec<std::sync::Mutex<Scratch<T>>>,
}

/// A thread's scratch: the pair kernel's, and per-pair output rows the packed layout copies
/// into place.
struct Scratch<T> {
    pair: PairScratch<T>,
    /// `[Lq, dh]`: a pair's output or `dq` rows.
    rows_q: Vec<T>,
    /// `[Lk, dh]` each: a pair's `dk` and `dv` rows.
    rows_k: Vec<T>,
    rows_v: Vec<T>,
}

impl<T: Float> ScratchPool<T> {
    fn new(dims: [usize; 5], packed: bool) -> Self {
        let threads = rayon::current_num_threads().max(1);
        let [_, _, lq, lk, dh] = dims;
        let rows = |n: usize| vec![T::ZERO; if packed { n * dh } else { 0 }];
        Self {
            slots: (0..threads)
                .map(|_| {
                    std::sync::Mutex::new(Scratch {
                        pair: PairScratch::new(dims),
                        rows_q: rows(lq),
                        rows_k: rows(lk),
                        rows_v: rows(lk),
                    })
                })
                .collect(),
        }
    }

    /// The calling thread's scratch (uncontended: one slot per pool thread).
    fn get(&self) -> std::sync::MutexGuard<'_, Scratch<T>> {
        let slot = rayon::current_thread_index().unwrap_or(0) % self.slots.len();
        self.slots[slot]
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

/// Copies `rows` (`[n, dh]`, contiguous) into `dst` at `offset`, rows `stride` apart.
#[inline]
fn scatter_rows<T: Float>(rows: &[T], dh: usize, dst: &mut [T], offset: usize, stride: usize) {
    for (j, r) in rows.chunks_exact(dh).enumerate() {
        dst[offset + j * stride..][..dh].copy_from_slice(r);
    }
}

/// The two layouts' operands and where their rows live.
enum Inputs<T: Float> {
    /// `q`, `k`, `v` `[batch, heads, L, d_head]`.
    Split {
        q: Tensor<T>,
        k: Tensor<T>,
        v: Tensor<T>,
    },
    /// `q` `[batch, Lq, heads · d_head]`, `kv` `[batch, Lk, 2 · heads · d_head]`.
    Packed { q: Tensor<T>, kv: Tensor<T> },
}

impl<T: Float> Inputs<T> {
    fn is_packed(&self) -> bool {
        matches!(self, Inputs::Packed { .. })
    }

    /// The pair problem over these inputs.
    fn problem<'a>(
        &'a self,
        dims: [usize; 5],
        bias: Option<(&'a [T], &'a Broadcast)>,
        mask: Option<(&'a [bool], &'a Broadcast)>,
    ) -> Problem<'a, T> {
        let [_, heads, lq, lk, dh] = dims;
        let scale = T::ONE / T::from_usize(dh).sqrt();
        match self {
            Inputs::Split { q, k, v } => Problem {
                q: q.data(),
                k: k.data(),
                v: v.data(),
                q_at: Place::split(heads, lq, dh),
                k_at: Place::split(heads, lk, dh),
                v_at: Place::split(heads, lk, dh),
                bias,
                mask,
                dims,
                scale,
            },
            Inputs::Packed { q, kv } => {
                let width = heads * dh;
                Problem {
                    q: q.data(),
                    k: kv.data(),
                    v: kv.data(),
                    q_at: Place::packed(0, lq, width, dh),
                    k_at: Place::packed(0, lk, 2 * width, dh),
                    v_at: Place::packed(width, lk, 2 * width, dh),
                    bias,
                    mask,
                    dims,
                    scale,
                }
            }
        }
    }
}

/// Forward of every pair: the output (in the layout of `q`), the row statistics
/// `[batch, heads, Lq, 2]` and, if asked, the probabilities `[batch, heads, Lq, Lk]`.
fn forward_all<T: Float>(
    problem: &Problem<'_, T>,
    packed: bool,
    return_weights: bool,
) -> (Vec<T>, Vec<T>, Vec<T>) {
    let [batch, heads, lq, lk, dh] = problem.dims;
    let pairs = batch * heads;
    let mut out = Output::new(pairs * lq * dh);
    let mut stats = Output::new(pairs * lq * 2);
    let mut weights = Output::new(if return_weights { pairs * lq * lk } else { 0 });
    let pool = ScratchPool::new(problem.dims, packed);
    // A work item: one pair (split layout) or one batch item's heads (packed).
    let (items, per_item) = if packed { (batch, heads) } else { (pairs, 1) };
    out.chunks(per_item * lq * dh, items)
        .zip(stats.chunks(per_item * 2 * lq, items))
        .zip(weights.chunks(per_item * lq * lk, items))
        .enumerate()
        .for_each(|(item, ((out, stats), w))| {
            let (out, stats, w) = (out.zeroed(), stats.zeroed(), w.zeroed());
            let mut guard = pool.get();
            let sc = &mut *guard;
            for hh in 0..per_item {
                let (b, h) = if packed {
                    (item, hh)
                } else {
                    (item / heads, item % heads)
                };
                let stats = &mut stats[hh * 2 * lq..][..2 * lq];
                let w = if w.is_empty() {
                    &mut [][..]
                } else {
                    &mut w[hh * lq * lk..][..lq * lk]
                };
                if packed {
                    forward_pair(problem, &mut sc.pair, (b, h), &mut sc.rows_q, stats, w);
                    scatter_rows(&sc.rows_q, dh, out, hh * dh, heads * dh);
                } else {
                    forward_pair(problem, &mut sc.pair, (b, h), out, stats, w);
                }
            }
        });
    (out.into_vec(), stats.into_vec(), weights.into_vec())
}

/// What backward needs.
struct FusedAttention<T: Float> {
    inputs: Inputs<T>,
    bias: Option<Tensor<T>>,
    mask: Option<Tensor<bool>>,
    out: Tensor<T>,
    /// Per query row: the score maximum and `1/Σ exp(s − max)` (`-inf` and 0 for a row with
    /// every key masked). Saving the pair instead of the log-sum-exp spares a logarithm per
    /// row in forward; backward recomputes `P = exp(S − max) · inv`.
    stats: Vec<T>,
    dims: [usize; 5],
}

impl<T: Float> CustomOp<T> for FusedAttention<T> {
    fn name(&self) -> &str {
        "fused_attention"
    }

    fn backward(&self, g: &Tensor<T>, needs: &[bool]) -> Vec<Option<Tensor<T>>> {
        let [batch, heads, lq, lk, dh] = self.dims;
        let full = [batch, heads, lq, lk];
        let bias_at = self.bias.as_ref().map(|b| Broadcast::new(b.shape(), &full));
        let mask_at = self.mask.as_ref().map(|m| Broadcast::new(m.shape(), &full));
        let problem = self.inputs.problem(
            self.dims,
            self.bias
                .as_ref()
                .map(|b| (b.data(), bias_at.as_ref().unwrap())),
            self.mask
                .as_ref()
                .map(|m| (m.data(), mask_at.as_ref().unwrap())),
        );
        let packed = self.inputs.is_packed();
        let operands = if packed { 2 } else { 3 };
        let want_bias = needs.get(operands).copied().unwrap_or(false);
        let pairs = batch * heads;
        let (go, out, stats) = (g.data(), self.out.data(), &self.stats);
        let pool = ScratchPool::new(self.dims, packed);
        let mut dq = Output::new(pairs * lq * dh);
        let mut ds_full = Output::new(if want_bias { pairs * lq * lk } else { 0 });
        let mut grads: Vec<Option<Tensor<T>>> = if packed {
            // One work item per batch item: its heads in turn, each pair's dq, dk, dv rows
            // copied into place from the thread's scratch.
            let mut dkv = Output::new(pairs * lk * 2 * dh);
            dq.chunks(heads * lq * dh, batch)
                .zip(dkv.chunks(heads * lk * 2 * dh, batch))
                .zip(ds_full.chunks(heads * lq * lk, batch))
                .zip(stats.par_chunks((heads * 2 * lq).max(1)))
                .enumerate()
                .for_each(|(b, (((dq, dkv), ds), stats))| {
                    let (dq, dkv, ds) = (dq.zeroed(), dkv.zeroed(), ds.zeroed());
                    let mut guard = pool.get();
                    let Scratch {
                        pair,
                        rows_q,
                        rows_k,
                        rows_v,
                    } = &mut *guard;
                    let width = heads * dh;
                    for h in 0..heads {
                        let ds = if ds.is_empty() {
                            &mut [][..]
                        } else {
                            &mut ds[h * lq * lk..][..lq * lk]
                        };
                        let grads = PairGrads {
                            dq: rows_q,
                            dk: rows_k,
                            dv: rows_v,
                            ds,
                        };
                        let stats = &stats[h * 2 * lq..][..2 * lq];
                        backward_pair(&problem, pair, (b, h), (go, out), stats, grads);
                        scatter_rows(rows_q, dh, dq, h * dh, width);
                        scatter_rows(rows_k, dh, dkv, h * dh, 2 * width);
                        scatter_rows(rows_v, dh, dkv, width + h * dh, 2 * width);
                    }
                });
            let (dq, dkv) = (dq.into_vec(), dkv.into_vec());
            let Inputs::Packed { q, kv } = &self.inputs else {
                unreachable!("packed")
            };
            vec![
                needs[0].then(|| Tensor::from_vec(dq, q.shape())),
                needs[1].then(|| Tensor::from_vec(dkv, kv.shape())),
            ]
        } else {
            let mut dk = Output::new(pairs * lk * dh);
            let mut dv = Output::new(pairs * lk * dh);
            dq.chunks(lq * dh, pairs)
                .zip(dk.chunks(lk * dh, pairs))
                .zip(dv.chunks(lk * dh, pairs))
                .zip(ds_full.chunks(lq * lk, pairs))
                .enumerate()
                .for_each(|(bh, (((dq, dk), dv), ds))| {
                    let grads = PairGrads {
                        dq: dq.zeroed(),
                        dk: dk.zeroed(),
                        dv: dv.zeroed(),
                        ds: ds.zeroed(),
                    };
                    let mut guard = pool.get();
                    let stats = &stats[bh * 2 * lq..][..2 * lq];
                    let pair = (bh / heads, bh % heads);
                    backward_pair(&problem, &mut guard.pair, pair, (go, out), stats, grads);
                });
            let (dq, dk, dv) = (dq.into_vec(), dk.into_vec(), dv.into_vec());
            let Inputs::Split { q, k, .. } = &self.inputs else {
                unreachable!("split")
            };
            vec![
                needs[0].then(|| Tensor::from_vec(dq, q.shape())),
                needs[1].then(|| Tensor::from_vec(dk, k.shape())),
                needs[2].then(|| Tensor::from_vec(dv, k.shape())),
            ]
        };
        let ds_full = ds_full.into_vec();
        if let Some(b) = &self.bias {
            grads.push(
                want_bias.then(|| sum_to_shape(&Tensor::from_vec(ds_full, &full), b.shape())),
            );
        }
        grads
    }
}

/// Runs the forward pass over `inputs` and records the op on the tape (`operands`: the
/// layout's tensors, the bias appended); the output has the shape of the first operand.
fn record<T: Float>(
    operands: Vec<&Var<T>>,
    inputs: Inputs<T>,
    bias: Option<&Var<T>>,
    mask: Option<&Tensor<bool>>,
    dims: [usize; 5],
    return_weights: bool,
) -> AttentionOutput<T> {
    let [batch, heads, lq, lk, _] = dims;
    let (out, stats, weights) = run_forward(&inputs, dims, bias, mask, return_weights);
    let out = Tensor::from_vec(out, operands[0].shape());
    let op = FusedAttention {
        inputs,
        bias: bias.map(|b| b.value().clone()),
        mask: mask.cloned(),
        out: out.clone(),
        stats,
        dims,
    };
    let mut operands = operands;
    operands.extend(bias);
    AttentionOutput {
        out: Var::custom(&operands, out, op),
        weights: return_weights.then(|| Tensor::from_vec(weights, &[batch, heads, lq, lk])),
    }
}

/// Fused `softmax(Q Kᵀ/√d + B, mask) V` on `[batch, heads, L, d_head]` tensors; see the
/// module documentation.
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
    let dims = check_shapes(q, k, v, bias, mask);
    let inputs = Inputs::Split {
        q: q.value().clone(),
        k: k.value().clone(),
        v: v.value().clone(),
    };
    record(vec![q, k, v], inputs, bias, mask, dims, return_weights)
}

/// Fused attention on the projections' own layout: `q` `[batch, Lq, heads · d_head]`,
/// `kv` `[batch, Lk, 2 · heads · d_head]` (each token's keys for every head, then its
/// values), bias and mask broadcastable to `[batch, heads, Lq, Lk]`. Returns
/// `[batch, Lq, heads · d_head]` (heads side by side in each row) and, if asked, the
/// probabilities `[batch, heads, Lq, Lk]`. The same function as [`attention`] on the
/// split-out heads, without the copies.
///
/// # Panics
/// If `q` or `kv` is not rank 3 with matching batch and a width divisible into `heads`
/// heads (twice for `kv`), or the bias or mask does not broadcast.
#[track_caller]
pub fn attention_packed<T: Float>(
    q: &Var<T>,
    kv: &Var<T>,
    heads: usize,
    bias: Option<&Var<T>>,
    mask: Option<&Tensor<bool>>,
    return_weights: bool,
) -> AttentionOutput<T> {
    let (qs, ks) = (q.shape(), kv.shape());
    assert!(
        qs.len() == 3
            && ks.len() == 3
            && qs[0] == ks[0]
            && heads > 0
            && qs[2] > 0
            && qs[2] % heads == 0
            && ks[2] == 2 * qs[2],
        "attention_packed: q {qs:?} must be [batch, Lq, heads·d_head] and kv {ks:?} \
         [batch, Lk, 2·heads·d_head] with {heads} heads"
    );
    let dims = [qs[0], heads, qs[1], ks[1], qs[2] / heads];
    check_bias_and_mask("attention_packed", bias, mask, [qs[0], heads, qs[1], ks[1]]);
    let inputs = Inputs::Packed {
        q: q.value().clone(),
        kv: kv.value().clone(),
    };
    record(vec![q, kv], inputs, bias, mask, dims, return_weights)
}

/// The forward pass over `inputs`.
fn run_forward<T: Float>(
    inputs: &Inputs<T>,
    dims: [usize; 5],
    bias: Option<&Var<T>>,
    mask: Option<&Tensor<bool>>,
    return_weights: bool,
) -> (Vec<T>, Vec<T>, Vec<T>) {
    let [batch, heads, lq, lk, _] = dims;
    let full = [batch, heads, lq, lk];
    let bias_at = bias.map(|b| Broadcast::new(b.shape(), &full));
    let mask_at = mask.map(|m| Broadcast::new(m.shape(), &full));
    let bias_value = bias.map(|b| b.value().clone());
    let problem = inputs.problem(
        dims,
        bias_value
            .as_ref()
            .map(|b| (b.data(), bias_at.as_ref().unwrap())),
        mask.map(|m| (m.data(), mask_at.as_ref().unwrap())),
    );
    forward_all(&problem, inputs.is_packed(), return_weights)
}
