//! The fused attention kernel and its hand-written backward.
//!
//! Forward, per (batch, head) pair and query row: scores `s_j = scale·q·k_j + b_j` with the
//! mask applied and the row maximum taken in the same pass, a vectorised `exp` and sum in a
//! reused scratch row, then `o = Σ_j p_j v_j`. Only the output and the log-sum-exp of each
//! row are saved. Backward recomputes each probability row from the saved log-sum-exp
//! (`p_j = exp(s_j − lse)`) instead of storing the `[Lq, Lk]` probability matrices, then
//! forms `dV += p dO`, `dS = p ⊙ (dO·V − dO·O)`, `dQ = scale·dS K`, `dK = scale·dSᵀ Q`, and
//! `dB = dS` summed over the axes the bias was broadcast along. (batch, head) pairs are
//! spread over the rayon pool; each pair writes only its own slices, so results do not depend
//! on the thread count.

use autograd::kernels::reduce::{sum_slice, sum_to_shape};
use autograd::shape::broadcast_strides;
use autograd::{CustomOp, Float, Tensor, Var};
use rayon::prelude::*;

use super::{AttentionOutput, check_shapes};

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

/// `y += a·x`.
#[inline]
fn axpy<T: Float>(y: &mut [T], a: T, x: &[T]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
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

impl<T: Float> Problem<'_, T> {
    /// Fills `s` with the masked, biased, scaled scores of query row `i` of pair `bh` and
    /// returns the row maximum (`-inf` when every key is masked).
    #[inline]
    fn scores(&self, bh: usize, i: usize, s: &mut [T]) -> T {
        let [_, heads, lq, lk, dh] = self.dims;
        let (b, h) = (bh / heads, bh % heads);
        let qi = &self.q[(bh * lq + i) * dh..][..dh];
        let keys = &self.k[bh * lk * dh..][..lk * dh];
        let mut max = T::NEG_INFINITY;
        for (j, (sj, kj)) in s.iter_mut().zip(keys.chunks_exact(dh)).enumerate() {
            let masked = self
                .mask
                .is_some_and(|(m, at)| m[at.row(b, h, i) + j * at.col()]);
            *sj = if masked {
                T::NEG_INFINITY
            } else {
                let bias = self
                    .bias
                    .map_or(T::ZERO, |(bv, at)| bv[at.row(b, h, i) + j * at.col()]);
                self.scale * dot(qi, kj) + bias
            };
            max = max.max(*sj);
        }
        max
    }
}

/// Per-thread scratch row.
fn scratch<T: Float>(lk: usize) -> Vec<T> {
    vec![T::ZERO; lk]
}

/// What backward needs.
struct FusedAttention<T: Float> {
    q: Tensor<T>,
    k: Tensor<T>,
    v: Tensor<T>,
    bias: Option<Tensor<T>>,
    mask: Option<Tensor<bool>>,
    out: Tensor<T>,
    lse: Vec<T>,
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
            bias: self.bias.as_ref().map(|b| (b.data(), bias_at.as_ref().unwrap())),
            mask: self.mask.as_ref().map(|m| (m.data(), mask_at.as_ref().unwrap())),
            dims: self.dims,
            scale: T::ONE / T::from_usize(dh).sqrt(),
        };
        let want_bias = needs.get(3).copied().unwrap_or(false);
        let pairs = batch * heads;
        let mut dq = vec![T::ZERO; pairs * lq * dh];
        let mut dk = vec![T::ZERO; pairs * lk * dh];
        let mut dv = vec![T::ZERO; pairs * lk * dh];
        let mut ds_full = vec![T::ZERO; if want_bias { pairs * lq * lk } else { 0 }];
        let (go, out, lse) = (g.data(), self.out.data(), &self.lse);
        let pair = |p: &mut Vec<T>, bh: usize, dq: &mut [T], dk: &mut [T], dv: &mut [T], ds: &mut [T]| {
            let qs = &problem.q[bh * lq * dh..][..lq * dh];
            let ks = &problem.k[bh * lk * dh..][..lk * dh];
            let vs = &problem.v[bh * lk * dh..][..lk * dh];
            for i in 0..lq {
                let l = lse[bh * lq + i];
                if l == T::NEG_INFINITY {
                    continue;
                }
                problem.scores(bh, i, p);
                p.iter_mut().for_each(|s| *s -= l);
                T::exp_slice(p);
                let doi = &go[(bh * lq + i) * dh..][..dh];
                let d_i = dot(doi, &out[(bh * lq + i) * dh..][..dh]);
                let qi = &qs[i * dh..][..dh];
                for j in 0..lk {
                    let pj = p[j];
                    if pj == T::ZERO {
                        continue;
                    }
                    let vj = &vs[j * dh..][..dh];
                    let dsj = pj * (dot(doi, vj) - d_i);
                    axpy(&mut dv[j * dh..][..dh], pj, doi);
                    axpy(&mut dq[i * dh..][..dh], problem.scale * dsj, &ks[j * dh..][..dh]);
                    axpy(&mut dk[j * dh..][..dh], problem.scale * dsj, qi);
                    if !ds.is_empty() {
                        ds[i * lk + j] = dsj;
                    }
                }
            }
        };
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
            .for_each_init(
                || scratch::<T>(lk),
                |p, (bh, (((dq, dk), dv), ds))| pair(p, bh, dq, dk, dv, ds),
            );
        let shape_q = self.q.shape();
        let shape_kv = self.k.shape();
        let mut grads = vec![
            needs[0].then(|| Tensor::from_vec(dq, shape_q)),
            needs[1].then(|| Tensor::from_vec(dk, shape_kv)),
            needs[2].then(|| Tensor::from_vec(dv, shape_kv)),
        ];
        if let Some(b) = &self.bias {
            grads.push(want_bias.then(|| sum_to_shape(&Tensor::from_vec(ds_full, &full), b.shape())));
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
    let mut lse = vec![T::ZERO; pairs * lq];
    let mut weights = vec![T::ZERO; if return_weights { pairs * lq * lk } else { 0 }];
    let weight_chunk = if return_weights { lq * lk } else { 0 };
    let pair = |s: &mut Vec<T>, bh: usize, out: &mut [T], lse: &mut [T], w: &mut [T]| {
        let vs = &problem.v[bh * lk * dh..][..lk * dh];
        for i in 0..lq {
            let max = problem.scores(bh, i, s);
            if max == T::NEG_INFINITY {
                lse[i] = T::NEG_INFINITY;
                continue;
            }
            s.iter_mut().for_each(|x| *x -= max);
            T::exp_slice(s);
            let sum = sum_slice(s);
            let inv = T::ONE / sum;
            let oi = &mut out[i * dh..][..dh];
            for (j, &pj) in s.iter().enumerate() {
                if pj != T::ZERO {
                    axpy(oi, pj * inv, &vs[j * dh..][..dh]);
                }
            }
            lse[i] = max + sum.ln();
            if !w.is_empty() {
                for (wj, &pj) in w[i * lk..][..lk].iter_mut().zip(s.iter()) {
                    *wj = pj * inv;
                }
            }
        }
    };
    let weight_chunks: Vec<&mut [T]> = if return_weights && weight_chunk > 0 {
        weights.chunks_mut(weight_chunk).collect()
    } else {
        (0..pairs).map(|_| &mut [][..]).collect()
    };
    out.par_chunks_mut((lq * dh).max(1))
        .zip(lse.par_chunks_mut(lq.max(1)))
        .zip(weight_chunks.into_par_iter())
        .enumerate()
        .for_each_init(
            || scratch::<T>(lk),
            |s, (bh, ((out, lse), w))| pair(s, bh, out, lse, w),
        );
    let out = Tensor::from_vec(out, &[batch, heads, lq, dh]);
    let op = FusedAttention {
        q: q.value().clone(),
        k: k.value().clone(),
        v: v.value().clone(),
        bias: bias.map(|b| b.value().clone()),
        mask: mask.cloned(),
        out: out.clone(),
        lse,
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
