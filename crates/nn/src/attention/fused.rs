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

/// Per-thread scratch: the pair's keys and values transposed to `[d_head, Lk]`, so a score
/// row is `d_head` contiguous multiply-adds over `Lk`, and two rows of length `Lk`.
struct Scratch<T> {
    kt: Vec<T>,
    vt: Vec<T>,
    row: Vec<T>,
    row2: Vec<T>,
}

impl<T: Float> Scratch<T> {
    fn new(lk: usize, dh: usize) -> Self {
        Self {
            kt: vec![T::ZERO; lk * dh],
            vt: vec![T::ZERO; lk * dh],
            row: vec![T::ZERO; lk],
            row2: vec![T::ZERO; lk],
        }
    }
}

/// `dst[c·rows + r] = src[r·cols + c]`.
#[inline]
fn transpose_into<T: Float>(src: &[T], rows: usize, cols: usize, dst: &mut [T]) {
    for (r, line) in src.chunks_exact(cols).enumerate() {
        for (c, &x) in line.iter().enumerate() {
            dst[c * rows + r] = x;
        }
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

    /// Fills `s` with the scaled, biased, masked scores of query row `i` of pair `bh` (keys
    /// transposed in `kt`) and returns the row maximum (`-inf` when every key is masked).
    #[inline]
    fn scores(&self, bh: usize, i: usize, qi: &[T], kt: &[T], s: &mut [T]) -> T {
        let [_, heads, _, lk, _] = self.dims;
        let (b, h) = (bh / heads, bh % heads);
        s.fill(T::ZERO);
        for (d, &qd) in qi.iter().enumerate() {
            axpy(s, qd * self.scale, &kt[d * lk..][..lk]);
        }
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
        s.iter().copied().fold(T::NEG_INFINITY, T::max)
    }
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
        let (go, out, lse) = (g.data(), self.out.data(), &self.lse);
        let pair = |sc: &mut Scratch<T>,
                    bh: usize,
                    dq: &mut [T],
                    dk: &mut [T],
                    dv: &mut [T],
                    ds: &mut [T]| {
            let (qs, ks, vs) = problem.blocks(bh);
            transpose_into(ks, lk, dh, &mut sc.kt);
            transpose_into(vs, lk, dh, &mut sc.vt);
            for i in 0..lq {
                let l = lse[bh * lq + i];
                if l == T::NEG_INFINITY {
                    continue;
                }
                let qi = &qs[i * dh..][..dh];
                let p = &mut sc.row;
                problem.scores(bh, i, qi, &sc.kt, p);
                p.iter_mut().for_each(|s| *s -= l);
                T::exp_slice(p);
                let doi = &go[(bh * lq + i) * dh..][..dh];
                let d_i = dot(doi, &out[(bh * lq + i) * dh..][..dh]);
                // dP = dO_i · V_jᵀ for every j, then dS = P ⊙ (dP − D_i), kept in row2.
                let dsr = &mut sc.row2;
                dsr.fill(T::ZERO);
                for (d, &g) in doi.iter().enumerate() {
                    axpy(dsr, g, &sc.vt[d * lk..][..lk]);
                }
                dsr.iter_mut()
                    .zip(p.iter())
                    .for_each(|(x, &pj)| *x = pj * (*x - d_i));
                let dqi = &mut dq[i * dh..][..dh];
                for j in 0..lk {
                    let (pj, dsj) = (p[j], dsr[j]);
                    if pj == T::ZERO {
                        continue;
                    }
                    axpy(dqi, problem.scale * dsj, &ks[j * dh..][..dh]);
                    axpy(&mut dk[j * dh..][..dh], problem.scale * dsj, qi);
                    axpy(&mut dv[j * dh..][..dh], pj, doi);
                }
                if !ds.is_empty() {
                    ds[i * lk..][..lk].copy_from_slice(dsr);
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
                || Scratch::new(lk, dh),
                |sc, (bh, (((dq, dk), dv), ds))| pair(sc, bh, dq, dk, dv, ds),
            );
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
    let mut lse = vec![T::ZERO; pairs * lq];
    let mut weights = vec![T::ZERO; if return_weights { pairs * lq * lk } else { 0 }];
    let weight_chunk = if return_weights { lq * lk } else { 0 };
    let pair = |sc: &mut Scratch<T>, bh: usize, out: &mut [T], lse: &mut [T], w: &mut [T]| {
        let (qs, ks, vs) = problem.blocks(bh);
        transpose_into(ks, lk, dh, &mut sc.kt);
        for i in 0..lq {
            let s = &mut sc.row;
            let max = problem.scores(bh, i, &qs[i * dh..][..dh], &sc.kt, s);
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
            || Scratch::new(lk, dh),
            |sc, (bh, ((out, lse), w))| pair(sc, bh, out, lse, w),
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
