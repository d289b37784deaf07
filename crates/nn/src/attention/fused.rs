//! The fused attention kernel and its hand-written backward, on the layout the projections
//! write: `q` `[batch, Lq, heads · d_head]` and `kv` `[batch, Lk, 2 · heads · d_head]`, output
//! `[batch, Lq, heads · d_head]` ready for the output projection, with no head split or merge
//! copies in either direction.
//!
//! What one (batch, head) pair computes is in [`super::pair`]. Work is spread over the rayon
//! pool by batch item (its heads in turn), with one scratch per thread, so every work item
//! writes only its own slices and results do not depend on the thread count.

use autograd::kernels::output::Output;
use autograd::kernels::reduce::sum_to_shape;
use autograd::{CustomOp, Float, Tensor, Var};
use rayon::prelude::*;

use super::pair::{
    Broadcast, PairGrads, PairScratch, Place, Problem, backward_pair, forward_pair, kept_exps,
    kept_exps_len,
};
use super::{AttentionOutput, check_shapes, prefetch};

/// One scratch per rayon thread, allocated once per call (not once per work item: rayon
/// splits work into many more items than threads, and fresh buffers cost page faults).
struct ScratchPool<T> {
    slots: Vec<std::sync::Mutex<Scratch<T>>>,
}

/// A thread's scratch: the pair kernel's, and a pair's output rows, copied into place.
struct Scratch<T> {
    pair: PairScratch<T>,
    /// `[Lq, dh]`: a pair's output or `dq` rows.
    rows_q: Vec<T>,
    /// `[heads, Lk, dh]` each: a batch item's `dk` and `dv` rows, head by head (put into
    /// the item's `dkv` rows once every head's are made: all keys, then all values).
    rows_k: Vec<T>,
    rows_v: Vec<T>,
}

impl<T: Float> ScratchPool<T> {
    fn new(dims: [usize; 5]) -> Self {
        let threads = rayon::current_num_threads().max(1);
        let [_, heads, lq, lk, dh] = dims;
        let rows = |n: usize| vec![T::ZERO; n * dh];
        Self {
            slots: (0..threads)
                .map(|_| {
                    std::sync::Mutex::new(Scratch {
                        pair: PairScratch::new(dims),
                        rows_q: rows(lq),
                        rows_k: rows(heads * lk),
                        rows_v: rows(heads * lk),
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

/// The most bytes of one batch item that [`prefetch_item`] asks for: half of a 32 KiB L1 data
/// cache. A larger item (the spatial shape's 64 keys: 48 KiB) would evict the rows the current
/// item is still reading (measured on an AMD EPYC Zen 3, session 28 of `docs/benchmarks.md`:
/// `spatial` forward 0.59 → 0.81 of PyTorch by minimum with no limit), and its pairs are long enough for the hardware prefetchers anyway.
const PREFETCH_MAX_BYTES: usize = 16 << 10;

/// Prefetches batch item `b`'s rows of `q`, `k` and `v` and of each of `like_q` (buffers laid
/// out as `q`: the output and its gradient in backward); nothing past the last item, nothing
/// for an item of more than [`PREFETCH_MAX_BYTES`].
fn prefetch_item<T: Float>(problem: &Problem<'_, T>, b: usize, like_q: &[&[T]]) {
    let (q_start, q_len) = problem.q_at.item(b);
    let (k_start, k_len) = problem.k_at.item(b);
    // Values packed after the keys in one buffer are inside the keys' block already.
    let (v_start, v_len) = if std::ptr::eq(problem.k, problem.v) {
        (0, 0)
    } else {
        problem.v_at.item(b)
    };
    let elements = q_len * (1 + like_q.len()) + k_len + v_len;
    if elements * std::mem::size_of::<T>() > PREFETCH_MAX_BYTES {
        return;
    }
    prefetch::block(problem.q, q_start, q_len);
    for buffer in like_q {
        prefetch::block(buffer, q_start, q_len);
    }
    prefetch::block(problem.k, k_start, k_len);
    prefetch::block(problem.v, v_start, v_len);
}

/// The operands in the projections' layout: `q` `[batch, Lq, heads · d_head]`, `kv`
/// `[batch, Lk, 2 · heads · d_head]` (each token's keys for every head, then its values), and
/// the bias and mask, each broadcastable to `[batch, heads, Lq, Lk]`.
struct Operands<T: Float> {
    q: Tensor<T>,
    kv: Tensor<T>,
    bias: Option<Tensor<T>>,
    mask: Option<Tensor<bool>>,
}

impl<T: Float> Operands<T> {
    /// Runs `f` on the pair problem over these operands (`dims`: batch, heads, Lq, Lk,
    /// d_head), for forward and backward alike.
    fn with_problem<R>(&self, dims: [usize; 5], f: impl FnOnce(&Problem<'_, T>) -> R) -> R {
        let [batch, heads, lq, lk, dh] = dims;
        let full = [batch, heads, lq, lk];
        let bias_at = self.bias.as_ref().map(|b| Broadcast::new(b.shape(), &full));
        let mask_at = self.mask.as_ref().map(|m| Broadcast::new(m.shape(), &full));
        let width = heads * dh;
        f(&Problem {
            q: self.q.data(),
            k: self.kv.data(),
            v: self.kv.data(),
            q_at: Place::packed(0, lq, width, dh),
            k_at: Place::packed(0, lk, 2 * width, dh),
            v_at: Place::packed(width, lk, 2 * width, dh),
            bias: self
                .bias
                .as_ref()
                .zip(bias_at.as_ref())
                .map(|(b, at)| (b.data(), at)),
            mask: self
                .mask
                .as_ref()
                .zip(mask_at.as_ref())
                .map(|(m, at)| (m.data(), at)),
            dims,
            scale: T::ONE / T::from_usize(dh).sqrt(),
        })
    }
}

/// What the forward of every pair makes: the output `[batch, Lq, heads · d_head]`, the row
/// statistics `[batch, heads, Lq, 2]`, if asked the probabilities `[batch, heads, Lq, Lk]`,
/// and if asked each pair's [`kept_exps`] in pair order (empty on a path that keeps none).
struct Forward<T> {
    out: Vec<T>,
    stats: Vec<T>,
    weights: Vec<T>,
    exps: Vec<T>,
}

/// Forward of every pair; `keep_exps`: keep what backward can read back (a recording tape).
fn forward_all<T: Float>(
    problem: &Problem<'_, T>,
    return_weights: bool,
    keep_exps: bool,
) -> Forward<T> {
    let [batch, heads, lq, lk, dh] = problem.dims;
    let pairs = batch * heads;
    let mut out = Output::new(pairs * lq * dh);
    let mut stats = Output::new(pairs * lq * 2);
    let mut weights = Output::new(if return_weights { pairs * lq * lk } else { 0 });
    let kept = if keep_exps {
        kept_exps_len::<T>(problem.dims)
    } else {
        0
    };
    let mut exps = Output::new(pairs * kept);
    let pool = ScratchPool::new(problem.dims);
    // A work item: one batch item's heads in turn.
    out.chunks(heads * lq * dh, batch)
        .zip(stats.chunks(heads * 2 * lq, batch))
        .zip(weights.chunks(heads * lq * lk, batch))
        .zip(exps.chunks(heads * kept, batch))
        .enumerate()
        .for_each(|(b, (((out, stats), w), exps))| {
            // Each head's columns of the item's output rows are put in place as they are
            // made (the output is written once, never zeroed first); so are the heads'
            // exponentials, one after another.
            let (mut out, stats, w) = (out.by_columns(lq), stats.zeroed(), w.zeroed());
            let mut exps = exps.by_columns(1);
            // The next item's rows (usually this thread's next item) while this one computes.
            prefetch_item(problem, b + 1, &[]);
            let mut guard = pool.get();
            let sc = &mut *guard;
            for h in 0..heads {
                let stats = &mut stats[h * 2 * lq..][..2 * lq];
                let w = if w.is_empty() {
                    &mut [][..]
                } else {
                    &mut w[h * lq * lk..][..lq * lk]
                };
                forward_pair(problem, &mut sc.pair, (b, h), &mut sc.rows_q, stats, w);
                out.put(&sc.rows_q);
                if kept > 0 {
                    exps.put(kept_exps(&sc.pair, kept));
                }
            }
            out.finish();
            exps.finish();
        });
    Forward {
        out: out.into_vec(),
        stats: stats.into_vec(),
        weights: weights.into_vec(),
        exps: exps.into_vec(),
    }
}

/// What backward needs.
struct FusedAttention<T: Float> {
    operands: Operands<T>,
    out: Tensor<T>,
    /// Per query row: the score maximum and `1/Σ exp(s − max)` (`-inf` and 0 for a row with
    /// every key masked). Saving the pair instead of the log-sum-exp spares a logarithm per
    /// row in forward; backward recomputes `P = exp(S − max) · inv` (or, where `exps` was
    /// kept, scales those by `inv`).
    stats: Vec<T>,
    /// Each pair's exponentials as its forward left them ([`kept_exps`], `[batch, heads,
    /// kept_exps_len]`), read back instead of recomputed; empty on a path that keeps none.
    /// They cost one `[Lq, Lk]` block a pair (sixteen queries a block) until backward.
    exps: Vec<T>,
    dims: [usize; 5],
}

impl<T: Float> CustomOp<T> for FusedAttention<T> {
    fn name(&self) -> &str {
        "fused_attention"
    }

    fn backward(&self, g: &Tensor<T>, needs: &[bool]) -> Vec<Option<Tensor<T>>> {
        self.operands
            .with_problem(self.dims, |problem| self.backward_on(problem, g, needs))
    }
}

impl<T: Float> FusedAttention<T> {
    /// Backward over `problem` (the saved operands' pairs): the gradients of `q`, `kv` and,
    /// when there is one, the bias.
    fn backward_on(
        &self,
        problem: &Problem<'_, T>,
        g: &Tensor<T>,
        needs: &[bool],
    ) -> Vec<Option<Tensor<T>>> {
        let [batch, heads, lq, lk, dh] = self.dims;
        // `q`, `kv`, then the bias.
        let want_bias = needs.get(2).copied().unwrap_or(false);
        let pairs = batch * heads;
        let (go, out, stats) = (g.data(), self.out.data(), &self.stats);
        let pool = ScratchPool::new(self.dims);
        let kept = self.exps.len() / pairs.max(1);
        let mut dq = Output::new(pairs * lq * dh);
        let mut ds_full = Output::new(if want_bias { pairs * lq * lk } else { 0 });
        // One work item per batch item: its heads in turn, each pair's dq, dk, dv rows
        // copied into place from the thread's scratch.
        let mut dkv = Output::new(pairs * lk * 2 * dh);
        dq.chunks(heads * lq * dh, batch)
            .zip(dkv.chunks(heads * lk * 2 * dh, batch))
            .zip(ds_full.chunks(heads * lq * lk, batch))
            .zip(stats.par_chunks((heads * 2 * lq).max(1)))
            .enumerate()
            .for_each(|(b, (((dq, dkv), ds), stats))| {
                // Written once each, head by head as `fused`'s forward writes its output.
                let (mut dq, mut dkv) = (dq.by_columns(lq), dkv.by_columns(lk));
                let ds = ds.zeroed();
                prefetch_item(problem, b + 1, &[go, out]);
                let mut guard = pool.get();
                let Scratch {
                    pair,
                    rows_q,
                    rows_k,
                    rows_v,
                } = &mut *guard;
                for h in 0..heads {
                    let ds = if ds.is_empty() {
                        &mut [][..]
                    } else {
                        &mut ds[h * lq * lk..][..lq * lk]
                    };
                    let grads = PairGrads {
                        dq: rows_q,
                        dk: &mut rows_k[h * lk * dh..][..lk * dh],
                        dv: &mut rows_v[h * lk * dh..][..lk * dh],
                        ds,
                    };
                    let stats = &stats[h * 2 * lq..][..2 * lq];
                    let exps = &self.exps[(b * heads + h) * kept..][..kept];
                    backward_pair(problem, pair, (b, h), (go, out), (stats, exps), grads);
                    dq.put(rows_q);
                }
                // Each key row holds every head's keys, then every head's values.
                for rows in [&rows_k, &rows_v] {
                    for head in rows.chunks_exact(lk * dh) {
                        dkv.put(head);
                    }
                }
                dq.finish();
                dkv.finish();
            });
        let (dq, dkv) = (dq.into_vec(), dkv.into_vec());
        let mut grads = vec![
            needs[0].then(|| Tensor::from_vec(dq, self.operands.q.shape())),
            needs[1].then(|| Tensor::from_vec(dkv, self.operands.kv.shape())),
        ];
        let ds_full = ds_full.into_vec();
        if let Some(b) = &self.operands.bias {
            let full = [batch, heads, lq, lk];
            grads.push(
                want_bias.then(|| sum_to_shape(&Tensor::from_vec(ds_full, &full), b.shape())),
            );
        }
        grads
    }
}

/// Fused `softmax(Q Kᵀ/√d + B, mask) V` on the projections' own layout: `q`
/// `[batch, Lq, heads · d_head]`, `kv` `[batch, Lk, 2 · heads · d_head]` (each token's keys
/// for every head, then its values), bias and mask broadcastable to `[batch, heads, Lq,
/// Lk]`. Returns `[batch, Lq, heads · d_head]` (heads side by side in each row, ready for
/// the output projection) and, if asked, the probabilities `[batch, heads, Lq, Lk]`.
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
    let dims = check_shapes("fused::attention", q, kv, heads, bias, mask);
    let [batch, heads, lq, lk, _] = dims;
    if batch * lq * lk == 0 {
        // No query or no key: nothing for a pair kernel to do (every output row is the zero
        // of a query without keys). The reference gives that, and its gradients, directly.
        return super::composed::attention(q, kv, heads, bias, mask, return_weights);
    }
    let operands = Operands {
        q: q.value().clone(),
        kv: kv.value().clone(),
        bias: bias.map(|b| b.value().clone()),
        mask: mask.cloned(),
    };
    let recording = q.requires_grad() || kv.requires_grad() || bias.is_some_and(Var::requires_grad);
    let forward = operands.with_problem(dims, |p| forward_all(p, return_weights, recording));
    let Forward {
        out,
        stats,
        weights,
        exps,
    } = forward;
    let out = Tensor::from_vec(out, q.shape());
    let op = FusedAttention {
        operands,
        out: out.clone(),
        stats,
        exps,
        dims,
    };
    let inputs: Vec<&Var<T>> = [q, kv].into_iter().chain(bias).collect();
    AttentionOutput {
        out: Var::custom(&inputs, out, op),
        weights: return_weights.then(|| Tensor::from_vec(weights, &[batch, heads, lq, lk])),
    }
}

#[cfg(test)]
mod tests {
    use autograd::{Tape, Tensor};

    use super::super::composed;

    /// Sequences without queries or without keys (the kernel's pairs would be empty) give
    /// the reference's output, weights and gradients: zero rows, and zero gradients.
    #[test]
    fn empty_sequences_give_the_references_results() {
        for (batch, lq, lk) in [(2, 3, 0), (2, 0, 3), (2, 0, 0), (0, 4, 4)] {
            let tape = Tape::new();
            let q = tape.leaf(Tensor::<f64>::from_fn(&[batch, lq, 8], |i| i as f64 * 0.1));
            let kv = tape.leaf(Tensor::<f64>::from_fn(&[batch, lk, 16], |i| i as f64 * 0.2));
            let fused = super::attention(&q, &kv, 2, None, None, true);
            let reference = composed::attention(&q, &kv, 2, None, None, true);
            assert_eq!(fused.out.shape(), [batch, lq, 8]);
            assert_eq!(fused.out.value().data(), reference.out.value().data());
            assert!(fused.out.value().data().iter().all(|&x| x == 0.0));
            let (w, w_ref) = (fused.weights.unwrap(), reference.weights.unwrap());
            assert_eq!((w.shape(), w.data()), (w_ref.shape(), w_ref.data()));
            let g = tape.backward_from(&fused.out, Tensor::from_fn(&[batch, lq, 8], |_| 1.0));
            for (leaf, shape) in [(&q, [batch, lq, 8]), (&kv, [batch, lk, 16])] {
                let grad = g.get(leaf).expect("a gradient for every input");
                assert_eq!(grad.shape(), shape, "batch {batch}, Lq {lq}, Lk {lk}");
                assert!(grad.data().iter().all(|&x| x == 0.0));
            }
        }
    }
}
