//! The fused attention kernel and its hand-written backward.
//!
//! Forward, per (batch, head) pair: `S = scale·Q Kᵀ` by one faer GEMM into a per-thread
//! scratch block; per row, bias, mask and maximum in one pass; then the exponentials and row
//! sums — for short rows (< 32 keys) one vectorised exp over the whole block, for long rows a
//! fused exp-and-sum per row — and `O = P V` by a second GEMM, each output row scaled by its
//! `1/sum` afterwards. Only the output and two numbers per row (maximum and `1/sum`) are
//! saved. Backward recomputes `P = exp(S − max)·inv` instead of storing every probability
//! matrix, then `dP = dO Vᵀ`, `dS = P ⊙ (dP − rowsum(dO ⊙ O))`, `dV = Pᵀ dO`,
//! `dQ = scale·dS K`, `dK = scale·dSᵀ Q` (four more GEMMs) and `dB = dS`, summed over the
//! axes the bias was broadcast along. (batch, head) pairs are spread over the rayon pool with
//! one scratch per thread; each pair writes only its own slices, so results do not depend on
//! the thread count. Pairs with at most `small::LANES` keys (the model's temporal and decoder
//! attention) compute their products with [`small`]'s register-blocked loops instead of faer,
//! whose small-matrix path spends most of its time packing such blocks (docs/benchmarks.md).

use autograd::kernels::reduce::{sum_slice, sum_to_shape};
use autograd::shape::broadcast_strides;
use autograd::{CustomOp, Float, Tensor, Var};
use faer::linalg::matmul::matmul as faer_matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use super::{AttentionOutput, check_shapes, small};

/// Dot product with eight independent accumulators (vectorises; fixed order).
#[inline]
fn dot<T: Float>(a: &[T], b: &[T]) -> T {
    let mut acc = [T::ZERO; 8];
    let mut ca = a.chunks_exact(8);
    let mut cb = b.chunks_exact(8);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut tail = T::ZERO;
    for (&x, &y) in ca.remainder().iter().zip(cb.remainder()) {
        tail += x * y;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// Maximum of a row with eight independent lanes (vectorises); `-inf` if empty.
#[inline]
fn row_max<T: Float>(s: &[T]) -> T {
    let mut acc = [T::NEG_INFINITY; 8];
    let mut chunks = s.chunks_exact(8);
    for c in &mut chunks {
        for l in 0..8 {
            acc[l] = acc[l].max(c[l]);
        }
    }
    let tail = chunks
        .remainder()
        .iter()
        .copied()
        .fold(T::NEG_INFINITY, T::max);
    let a = [
        acc[0].max(acc[4]),
        acc[1].max(acc[5]),
        acc[2].max(acc[6]),
        acc[3].max(acc[7]),
    ];
    a[0].max(a[2]).max(a[1].max(a[3])).max(tail)
}

/// Where the bias and the mask of pair `(b, h)`, row `i`, column `j` live.
#[derive(Clone)]
struct Broadcast {
    strides: Vec<usize>,
}

impl Broadcast {
    fn new(shape: &[usize], full: &[usize; 4]) -> Self {
        Self {
            strides: broadcast_strides(shape, full),
        }
    }

    #[inline]
    fn row(&self, b: usize, h: usize, i: usize) -> usize {
        b * self.strides[0] + h * self.strides[1] + i * self.strides[2]
    }

    #[inline]
    fn col(&self) -> usize {
        self.strides[3]
    }
}

/// Everything one (batch, head) pair reads.
struct Problem<'a, T> {
    q: &'a [T],
    k: &'a [T],
    v: &'a [T],
    bias: Option<(&'a [T], &'a Broadcast)>,
    mask: Option<(&'a [bool], &'a Broadcast)>,
    dims: [usize; 5],
    scale: T,
}

/// Per-thread scratch: two `[Lq, Lk]` blocks (scores/probabilities and their gradient),
/// and for the small path ([`small`], at most `LANES` keys) the packed operands.
struct Scratch<T> {
    block: Vec<T>,
    block2: Vec<T>,
    row_scale: Vec<T>,
    /// Small path: `Kᵀ` and `Vᵀ` padded to `LANES` columns (`[dh, LANES]`; the padding
    /// lanes stay zero: a scratch serves one call, so one shape).
    kt: Vec<T>,
    vt: Vec<T>,
    /// Small path: K, V, Q and dO with rows padded to a multiple of `LANES`.
    kp: Vec<T>,
    vp: Vec<T>,
    qp: Vec<T>,
    dop: Vec<T>,
    /// Small path: `Pᵀ` and `dSᵀ` (`[Lk, Lq]`).
    pt: Vec<T>,
    dst: Vec<T>,
}

impl<T: Float> Scratch<T> {
    fn new(dims: [usize; 5]) -> Self {
        let [_, _, lq, lk, dh] = dims;
        let z = |n: usize| vec![T::ZERO; if uses_small_path(lk) { n } else { 0 }];
        // Row copies are only needed when dh is not a multiple of the lane count.
        let dhp = if small::padded(dh) == dh {
            0
        } else {
            small::padded(dh)
        };
        Self {
            block: vec![T::ZERO; lq * lk],
            block2: vec![T::ZERO; lq * lk],
            row_scale: vec![T::ZERO; lq],
            kt: z(dh * small::LANES),
            vt: z(dh * small::LANES),
            kp: z(lk * dhp),
            vp: z(lk * dhp),
            qp: z(lq * dhp),
            dop: z(lq * dhp),
            pt: z(lk * lq),
            dst: z(lk * lq),
        }
    }
}

/// Whether pairs with `lk` keys take the small path ([`small`]) instead of faer GEMMs.
#[inline]
fn uses_small_path(lk: usize) -> bool {
    lk <= small::LANES
}

/// One scratch per rayon thread, allocated once per call (not once per work item: rayon
/// splits work into many more items than threads, and fresh buffers cost page faults).
struct ScratchPool<T> {
    slots: Vec<std::sync::Mutex<Scratch<T>>>,
}

impl<T: Float> ScratchPool<T> {
    fn new(dims: [usize; 5]) -> Self {
        let threads = rayon::current_num_threads().max(1);
        Self {
            slots: (0..threads)
                .map(|_| std::sync::Mutex::new(Scratch::new(dims)))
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

impl<T: Float> Problem<'_, T> {
    /// The pair's query, key and value blocks.
    #[inline]
    fn blocks(&self, bh: usize) -> (&[T], &[T], &[T]) {
        let [_, _, lq, lk, dh] = self.dims;
        (
            &self.q[bh * lq * dh..][..lq * dh],
            &self.k[bh * lk * dh..][..lk * dh],
            &self.v[bh * lk * dh..][..lk * dh],
        )
    }

    /// Adds the bias to a row of scaled scores, sets masked entries to `-inf` and returns the
    /// row maximum.
    #[inline]
    fn adjust_row(&self, bh: usize, i: usize, s: &mut [T]) -> T {
        let [_, heads, _, lk, _] = self.dims;
        let (b, h) = (bh / heads, bh % heads);
        if let Some((bias, at)) = self.bias {
            let (base, step) = (at.row(b, h, i), at.col());
            if step == 1 {
                s.iter_mut()
                    .zip(&bias[base..base + lk])
                    .for_each(|(x, &b)| *x += b);
            } else {
                s.iter_mut()
                    .enumerate()
                    .for_each(|(j, x)| *x += bias[base + j * step]);
            }
        }
        if let Some((mask, at)) = self.mask {
            let (base, step) = (at.row(b, h, i), at.col());
            for (j, x) in s.iter_mut().enumerate() {
                if mask[base + j * step] {
                    *x = T::NEG_INFINITY;
                }
            }
        }
        row_max(s)
    }

    /// `S = scale · Q Kᵀ` for pair `bh` into `s` (`[Lq, Lk]`), through faer.
    fn gemm_scores(&self, bh: usize, s: &mut [T]) {
        let [_, _, lq, lk, dh] = self.dims;
        let (qs, ks, _) = self.blocks(bh);
        gemm(
            s,
            lq,
            lk,
            mat(qs, lq, dh),
            mat(ks, lk, dh).transpose(),
            self.scale,
            false,
        );
    }
}

/// Rows shorter than this take the whole-block exp path in forward.
const SHORT_ROW: usize = 32;

/// A row-major view.
#[inline]
fn mat<T: Float>(data: &[T], rows: usize, cols: usize) -> MatRef<'_, T> {
    MatRef::from_row_major_slice(data, rows, cols)
}

/// `dst (rows × cols) = alpha · lhs · rhs`, or `+=` when `accumulate`, on one thread.
#[inline]
fn gemm<T: Float>(
    dst: &mut [T],
    rows: usize,
    cols: usize,
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
    alpha: T,
    accumulate: bool,
) {
    let dst = MatMut::from_row_major_slice_mut(dst, rows, cols);
    let accum = if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    };
    faer_matmul(dst, accum, lhs, rhs, alpha, Par::Seq);
}

/// What backward needs.
struct FusedAttention<T: Float> {
    q: Tensor<T>,
    k: Tensor<T>,
    v: Tensor<T>,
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
        let problem = Problem {
            q: self.q.data(),
            k: self.k.data(),
            v: self.v.data(),
            bias: self
                .bias
                .as_ref()
                .map(|b| (b.data(), bias_at.as_ref().unwrap())),
            mask: self
                .mask
                .as_ref()
                .map(|m| (m.data(), mask_at.as_ref().unwrap())),
            dims: self.dims,
            scale: T::ONE / T::from_usize(dh).sqrt(),
        };
        let want_bias = needs.get(3).copied().unwrap_or(false);
        let pairs = batch * heads;
        let mut dq = vec![T::ZERO; pairs * lq * dh];
        let mut dk = vec![T::ZERO; pairs * lk * dh];
        let mut dv = vec![T::ZERO; pairs * lk * dh];
        let mut ds_full = vec![T::ZERO; if want_bias { pairs * lq * lk } else { 0 }];
        let (go, out, stats) = (g.data(), self.out.data(), &self.stats);
        let pool = ScratchPool::new(self.dims);
        let ds_chunks: Vec<&mut [T]> = if want_bias && lq * lk > 0 {
            ds_full.chunks_mut(lq * lk).collect()
        } else {
            (0..pairs).map(|_| &mut [][..]).collect()
        };
        dq.par_chunks_mut((lq * dh).max(1))
            .zip(dk.par_chunks_mut((lk * dh).max(1)))
            .zip(dv.par_chunks_mut((lk * dh).max(1)))
            .zip(ds_chunks.into_par_iter())
            .enumerate()
            .for_each(|(bh, (((dq, dk), dv), ds))| {
                let mut sc = pool.get();
                backward_pair(&problem, &mut sc, bh, go, out, stats, dq, dk, dv, ds)
            });
        let shape_q = self.q.shape();
        let shape_kv = self.k.shape();
        let mut grads = vec![
            needs[0].then(|| Tensor::from_vec(dq, shape_q)),
            needs[1].then(|| Tensor::from_vec(dk, shape_kv)),
            needs[2].then(|| Tensor::from_vec(dv, shape_kv)),
        ];
        if let Some(b) = &self.bias {
            grads.push(
                want_bias.then(|| sum_to_shape(&Tensor::from_vec(ds_full, &full), b.shape())),
            );
        }
        grads
    }
}

/// Fused `softmax(Q Kᵀ/√d + B, mask) V`; see the module documentation.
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
    let [batch, heads, lq, lk, dh] = dims;
    let full = [batch, heads, lq, lk];
    let bias_at = bias.map(|b| Broadcast::new(b.shape(), &full));
    let mask_at = mask.map(|m| Broadcast::new(m.shape(), &full));
    let problem = Problem {
        q: q.value().data(),
        k: k.value().data(),
        v: v.value().data(),
        bias: bias.map(|b| (b.value().data(), bias_at.as_ref().unwrap())),
        mask: mask.map(|m| (m.data(), mask_at.as_ref().unwrap())),
        dims,
        scale: T::ONE / T::from_usize(dh).sqrt(),
    };
    let pairs = batch * heads;
    let mut out = vec![T::ZERO; pairs * lq * dh];
    let mut stats = vec![T::ZERO; pairs * lq * 2];
    let mut weights = vec![T::ZERO; if return_weights { pairs * lq * lk } else { 0 }];
    let weight_chunk = if return_weights { lq * lk } else { 0 };
    let pool = ScratchPool::new(dims);
    let weight_chunks: Vec<&mut [T]> = if return_weights && weight_chunk > 0 {
        weights.chunks_mut(weight_chunk).collect()
    } else {
        (0..pairs).map(|_| &mut [][..]).collect()
    };
    out.par_chunks_mut((lq * dh).max(1))
        .zip(stats.par_chunks_mut((2 * lq).max(1)))
        .zip(weight_chunks.into_par_iter())
        .enumerate()
        .for_each(|(bh, ((out, stats), w))| {
            let mut sc = pool.get();
            forward_pair(&problem, &mut sc, bh, out, stats, w)
        });
    let out = Tensor::from_vec(out, &[batch, heads, lq, dh]);
    let op = FusedAttention {
        q: q.value().clone(),
        k: k.value().clone(),
        v: v.value().clone(),
        bias: bias.map(|b| b.value().clone()),
        mask: mask.cloned(),
        out: out.clone(),
        stats,
        dims,
    };
    let mut operands = vec![q, k, v];
    operands.extend(bias);
    let out = Var::custom(&operands, out, op);
    AttentionOutput {
        out,
        weights: return_weights.then(|| Tensor::from_vec(weights, &full)),
    }
}

/// Forward of one (batch, head) pair: `S = scale·QKᵀ` by faer, bias, mask and softmax row by row
/// in place, then `O = P V` by faer.
fn forward_pair<T: Float>(
    problem: &Problem<'_, T>,
    sc: &mut Scratch<T>,
    bh: usize,
    out: &mut [T],
    stats: &mut [T],
    w: &mut [T],
) {
    let [_, _, lq, lk, dh] = problem.dims;
    let (qs, ks, vs) = problem.blocks(bh);
    let is_small = uses_small_path(lk);
    let p = &mut sc.block;
    if is_small {
        small::transpose_padded(ks, lk, dh, &mut sc.kt);
        small::a_bt(qs, lq, dh, &sc.kt, lk, problem.scale, p);
    } else {
        problem.gemm_scores(bh, p);
    }
    let inv = &mut sc.row_scale;
    if lk < SHORT_ROW {
        // Short rows: shift every row by its maximum, one exp over the whole block (full
        // vector lanes instead of a padded tail per row), then the row sums.
        for (i, row) in p.chunks_exact_mut(lk).enumerate() {
            let max = problem.adjust_row(bh, i, row);
            stats[2 * i] = max;
            if max == T::NEG_INFINITY {
                row.fill(T::NEG_INFINITY);
            } else {
                row.iter_mut().for_each(|x| *x -= max);
            }
        }
        T::exp_slice(p);
        for (i, row) in p.chunks_exact(lk).enumerate() {
            inv[i] = if stats[2 * i] == T::NEG_INFINITY {
                T::ZERO
            } else {
                T::ONE / sum_slice(row)
            };
        }
    } else {
        for (i, row) in p.chunks_exact_mut(lk).enumerate() {
            let max = problem.adjust_row(bh, i, row);
            stats[2 * i] = max;
            if max == T::NEG_INFINITY {
                row.fill(T::ZERO);
                inv[i] = T::ZERO;
                continue;
            }
            // Unnormalised numerators and their sum in one pass; the 1/sum is applied to the
            // (narrower) output rows after the GEMM instead of to every probability.
            inv[i] = T::ONE / T::exp_shift_sum(row, max);
        }
    }
    for i in 0..lq {
        stats[2 * i + 1] = inv[i];
    }
    if is_small {
        let vp = small::padded_rows(vs, lk, dh, &mut sc.vp);
        small::c_b(p, lq, lk, vp, dh, T::ONE, out);
    } else {
        gemm(out, lq, dh, mat(p, lq, lk), mat(vs, lk, dh), T::ONE, false);
    }
    for (o, &s) in out.chunks_exact_mut(dh).zip(inv.iter()) {
        o.iter_mut().for_each(|x| *x *= s);
    }
    if !w.is_empty() {
        for ((wr, pr), &s) in w
            .chunks_exact_mut(lk)
            .zip(p.chunks_exact(lk))
            .zip(inv.iter())
        {
            wr.iter_mut().zip(pr).for_each(|(w, &p)| *w = p * s);
        }
    }
}

/// Backward of one (batch, head) pair: recompute `P = exp(S − max)·inv`, then by faer
/// `dP = dO Vᵀ`, `dV = Pᵀ dO`, `dQ = scale·dS K`, `dK = scale·dSᵀ Q` with
/// `dS = P ⊙ (dP − rowsum(dO ⊙ O))`.
#[allow(clippy::too_many_arguments)]
fn backward_pair<T: Float>(
    problem: &Problem<'_, T>,
    sc: &mut Scratch<T>,
    bh: usize,
    go: &[T],
    out: &[T],
    stats: &[T],
    dq: &mut [T],
    dk: &mut [T],
    dv: &mut [T],
    ds: &mut [T],
) {
    let [_, _, lq, lk, dh] = problem.dims;
    let (qs, ks, vs) = problem.blocks(bh);
    let dos = &go[bh * lq * dh..][..lq * dh];
    let os = &out[bh * lq * dh..][..lq * dh];
    let is_small = uses_small_path(lk);
    let (p, dsb) = (&mut sc.block, &mut sc.block2);
    if is_small {
        small::transpose_padded(ks, lk, dh, &mut sc.kt);
        small::a_bt(qs, lq, dh, &sc.kt, lk, problem.scale, p);
    } else {
        problem.gemm_scores(bh, p);
    }
    for (i, row) in p.chunks_exact_mut(lk).enumerate() {
        let max = stats[2 * (bh * lq + i)];
        if max == T::NEG_INFINITY {
            row.fill(T::NEG_INFINITY);
            continue;
        }
        problem.adjust_row(bh, i, row);
        row.iter_mut().for_each(|x| *x -= max);
    }
    // P = exp(S − max) · inv over the whole block at once (fully masked rows give 0).
    T::exp_slice(p);
    for (i, row) in p.chunks_exact_mut(lk).enumerate() {
        let inv = stats[2 * (bh * lq + i) + 1];
        row.iter_mut().for_each(|x| *x *= inv);
    }
    if is_small {
        small::transpose_padded(vs, lk, dh, &mut sc.vt);
        small::a_bt(dos, lq, dh, &sc.vt, lk, T::ONE, dsb);
    } else {
        gemm(
            dsb,
            lq,
            lk,
            mat(dos, lq, dh),
            mat(vs, lk, dh).transpose(),
            T::ONE,
            false,
        );
    }
    for (i, (dsr, pr)) in dsb.chunks_exact_mut(lk).zip(p.chunks_exact(lk)).enumerate() {
        let d_i = dot(&dos[i * dh..][..dh], &os[i * dh..][..dh]);
        dsr.iter_mut()
            .zip(pr)
            .for_each(|(x, &pj)| *x = pj * (*x - d_i));
    }
    if is_small {
        // dV = Pᵀ dO, dQ = scale·dS K, dK = scale·dSᵀ Q on the small path.
        small::transpose(p, lq, lk, &mut sc.pt);
        small::transpose(dsb, lq, lk, &mut sc.dst);
        let dop = small::padded_rows(dos, lq, dh, &mut sc.dop);
        small::c_b(&sc.pt, lk, lq, dop, dh, T::ONE, dv);
        let kp = small::padded_rows(ks, lk, dh, &mut sc.kp);
        small::c_b(dsb, lq, lk, kp, dh, problem.scale, dq);
        let qp = small::padded_rows(qs, lq, dh, &mut sc.qp);
        small::c_b(&sc.dst, lk, lq, qp, dh, problem.scale, dk);
        if !ds.is_empty() {
            ds.copy_from_slice(dsb);
        }
        return;
    }
    gemm(
        dv,
        lk,
        dh,
        mat(p, lq, lk).transpose(),
        mat(dos, lq, dh),
        T::ONE,
        false,
    );
    gemm(
        dq,
        lq,
        dh,
        mat(dsb, lq, lk),
        mat(ks, lk, dh),
        problem.scale,
        false,
    );
    gemm(
        dk,
        lk,
        dh,
        mat(dsb, lq, lk).transpose(),
        mat(qs, lq, dh),
        problem.scale,
        false,
    );
    if !ds.is_empty() {
        ds.copy_from_slice(dsb);
    }
}
