//! Fused layer normalisation over the last axis with an affine transform.

use rayon::prelude::*;

use super::output::{Chunk, Output, filled};
use super::reduce::sum_slice;
use super::{PARALLEL_CHUNK, PARALLEL_MIN_ELEMENTS};
use crate::element::Float;
use crate::tensor::Tensor;

/// What the forward pass keeps for backward: the normalised input and `1/σ` per row.
pub struct LayerNormSaved<T> {
    /// `(x − μ)/σ`, the input's shape.
    pub xhat: Tensor<T>,
    /// `1/sqrt(var + eps)` per row.
    pub rstd: Vec<T>,
}

/// One row block of [`layer_norm`]'s outputs: its index and its `y`, `x̂` and `1/σ` chunks.
type RowBlock<'a, T> = (usize, ((Chunk<'a, T>, Chunk<'a, T>), Chunk<'a, T>));

/// `y = γ ⊙ (x − μ)/sqrt(σ² + eps) + β` over the last axis (biased variance, as PyTorch).
///
/// # Panics
/// If `gamma` or `beta` is not a vector of the last dimension's length.
#[track_caller]
pub fn layer_norm<T: Float>(
    x: &Tensor<T>,
    gamma: &Tensor<T>,
    beta: &Tensor<T>,
    eps: T,
) -> (Tensor<T>, LayerNormSaved<T>) {
    let d = check_affine(x, gamma, beta);
    let rows = x.numel() / d.max(1);
    if d == 0 {
        return (
            Tensor::zeros(x.shape()),
            LayerNormSaved {
                xhat: Tensor::zeros(x.shape()),
                rstd: vec![T::ZERO; rows],
            },
        );
    }
    let (g, b, src) = (gamma.data(), beta.data(), x.data());
    let inv_d = T::ONE / T::from_usize(d);
    let row = |y: &mut [T], xh: &mut [T], x: &[T]| -> T {
        let (mean, rs) = moments(x, inv_d, eps);
        // Zipped (no bounds checks) so that the row vectorises; the same operations in the
        // same order as an indexed loop, so the same bits.
        for ((((y, xh), &x), &g), &b) in y.iter_mut().zip(xh.iter_mut()).zip(x).zip(g).zip(b) {
            *xh = (x - mean) * rs;
            *y = *xh * g + b;
        }
        rs
    };
    // Row blocks of about PARALLEL_CHUNK elements, zeroed by the thread that writes them.
    let block = PARALLEL_CHUNK.div_ceil(d);
    let count = rows.div_ceil(block);
    let (mut y, mut xhat, mut rstd) = (
        Output::new(x.numel()),
        Output::new(x.numel()),
        Output::new(rows),
    );
    let chunks = y
        .chunks(block * d, count)
        .zip(xhat.chunks(block * d, count))
        .zip(rstd.chunks(block, count))
        .enumerate();
    let fill = |(c, ((y, xh), r)): RowBlock<'_, T>| {
        let (y, xh, r) = (y.zeroed(), xh.zeroed(), r.zeroed());
        let x = &src[c * block * d..][..y.len()];
        for (((y, xh), r), x) in y
            .chunks_mut(d)
            .zip(xh.chunks_mut(d))
            .zip(r.iter_mut())
            .zip(x.chunks(d))
        {
            *r = row(y, xh, x);
        }
    };
    if x.numel() >= PARALLEL_MIN_ELEMENTS {
        chunks.for_each(fill);
    } else {
        chunks.with_min_len(usize::MAX).for_each(fill);
    }
    (
        Tensor::from_vec(y.into_vec(), x.shape()),
        LayerNormSaved {
            xhat: Tensor::from_vec(xhat.into_vec(), x.shape()),
            rstd: rstd.into_vec(),
        },
    )
}

/// [`layer_norm`] when nothing will be differentiated (a tape that records nothing): the
/// output only, without the normalised input and `1/σ` that backward would read. The same
/// arithmetic, so the same values.
///
/// # Panics
/// As [`layer_norm`].
#[track_caller]
pub fn layer_norm_inference<T: Float>(
    x: &Tensor<T>,
    gamma: &Tensor<T>,
    beta: &Tensor<T>,
    eps: T,
) -> Tensor<T> {
    let d = check_affine(x, gamma, beta);
    if d == 0 {
        return Tensor::zeros(x.shape());
    }
    let (g, b, src) = (gamma.data(), beta.data(), x.data());
    let inv_d = T::ONE / T::from_usize(d);
    let block = PARALLEL_CHUNK.div_ceil(d) * d;
    let parallel = x.numel() >= PARALLEL_MIN_ELEMENTS;
    let y = filled(x.numel(), block, parallel, |c, y| {
        let x = &src[c * block..][..y.len()];
        for (y, x) in y.chunks_mut(d).zip(x.chunks(d)) {
            let (mean, rs) = moments(x, inv_d, eps);
            for (((y, &x), &g), &b) in y.iter_mut().zip(x).zip(g).zip(b) {
                *y = (x - mean) * rs * g + b;
            }
        }
    });
    Tensor::from_vec(y, x.shape())
}

/// The normalised width `d` (the last dimension), after checking that `gamma` and `beta`
/// are `[d]`.
#[track_caller]
fn check_affine<T: Float>(x: &Tensor<T>, gamma: &Tensor<T>, beta: &Tensor<T>) -> usize {
    let Some(&d) = x.shape().last() else {
        panic!("layer_norm: input must have rank >= 1, got a scalar")
    };
    assert!(
        gamma.shape() == [d] && beta.shape() == [d],
        "layer_norm: gamma {:?} and beta {:?} must both be [{d}] for input {:?}",
        gamma.shape(),
        beta.shape(),
        x.shape()
    );
    d
}

/// A row's mean and `1/sqrt(var + eps)` (biased variance).
#[inline]
fn moments<T: Float>(x: &[T], inv_d: T, eps: T) -> (T, T) {
    let mean = sum_slice(x) * inv_d;
    let var = sum_squared_deviations(x, mean) * inv_d;
    (mean, T::ONE / (var + eps).sqrt())
}

/// Gradients `(dx, dγ, dβ)` of layer norm given the upstream gradient `g`.
///
/// `dx = rstd · (ĝ − mean(ĝ) − x̂ · mean(ĝ ⊙ x̂))` with `ĝ = g ⊙ γ`. The parameter gradients
/// are summed over rows in fixed-size chunks, so the result does not depend on the thread count.
pub fn layer_norm_backward<T: Float>(
    saved: &LayerNormSaved<T>,
    gamma: &Tensor<T>,
    g: &Tensor<T>,
) -> (Tensor<T>, Tensor<T>, Tensor<T>) {
    let d = gamma.numel();
    let shape = g.shape();
    let mut dx = vec![T::ZERO; g.numel()];
    if d == 0 {
        return (
            Tensor::from_vec(dx, shape),
            Tensor::zeros(&[0]),
            Tensor::zeros(&[0]),
        );
    }
    let (gm, xh, gd) = (gamma.data(), saved.xhat.data(), g.data());
    let inv_d = T::ONE / T::from_usize(d);
    let row = |dx: &mut [T], xh: &[T], gr: &[T], rs: T| {
        let (sum_g, sum_gx) = gain_sums(gr, gm, xh);
        let (mean_g, mean_gx) = (sum_g * inv_d, sum_gx * inv_d);
        for (((dx, &g), &gamma), &xh) in dx.iter_mut().zip(gr).zip(gm).zip(xh) {
            *dx = rs * (g * gamma - mean_g - xh * mean_gx);
        }
    };
    if g.numel() >= PARALLEL_MIN_ELEMENTS {
        dx.par_chunks_mut(d)
            .zip(xh.par_chunks(d).zip(gd.par_chunks(d)))
            .zip(saved.rstd.par_iter())
            .for_each(|((dx, (xh, gr)), &rs)| row(dx, xh, gr, rs));
    } else {
        dx.chunks_mut(d)
            .zip(xh.chunks(d).zip(gd.chunks(d)))
            .zip(saved.rstd.iter())
            .for_each(|((dx, (xh, gr)), &rs)| row(dx, xh, gr, rs));
    }
    let rows_per_chunk = (PARALLEL_CHUNK / d).max(1);
    let partial = |(xh, gr): (&[T], &[T])| {
        let mut dg = vec![T::ZERO; d];
        let mut db = vec![T::ZERO; d];
        for (xr, grr) in xh.chunks(d).zip(gr.chunks(d)) {
            for (((dg, db), &g), &x) in dg.iter_mut().zip(db.iter_mut()).zip(grr).zip(xr) {
                *dg += g * x;
                *db += g;
            }
        }
        (dg, db)
    };
    let chunk = rows_per_chunk * d;
    let partials: Vec<(Vec<T>, Vec<T>)> = if g.numel() >= PARALLEL_MIN_ELEMENTS {
        xh.par_chunks(chunk)
            .zip(gd.par_chunks(chunk))
            .map(partial)
            .collect()
    } else {
        xh.chunks(chunk)
            .zip(gd.chunks(chunk))
            .map(partial)
            .collect()
    };
    let mut dgamma = vec![T::ZERO; d];
    let mut dbeta = vec![T::ZERO; d];
    for (pg, pb) in partials {
        dgamma.iter_mut().zip(pg).for_each(|(a, b)| *a += b);
        dbeta.iter_mut().zip(pb).for_each(|(a, b)| *a += b);
    }
    (
        Tensor::from_vec(dx, shape),
        Tensor::from_vec(dgamma, &[d]),
        Tensor::from_vec(dbeta, &[d]),
    )
}

/// Eight accumulators combined in a fixed order.
#[inline]
fn combine<T: Float>(acc: &[T; 8]) -> T {
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

/// `Σ (x − mean)²` with eight independent accumulators (vectorises; a single running sum
/// would serialise on the add latency, the bulk of a 64-wide row's normalisation).
fn sum_squared_deviations<T: Float>(x: &[T], mean: T) -> T {
    let mut acc = [T::ZERO; 8];
    let mut chunks = x.chunks_exact(8);
    for c in &mut chunks {
        let c: &[T; 8] = c.try_into().expect("chunks_exact(8) yields 8 values");
        for l in 0..8 {
            let v = c[l] - mean;
            acc[l] += v * v;
        }
    }
    let tail: T = chunks
        .remainder()
        .iter()
        .map(|&v| (v - mean) * (v - mean))
        .sum();
    combine(&acc) + tail
}

/// `(Σ_j g_j γ_j, Σ_j g_j γ_j x̂_j)` over a row, eight accumulators each.
fn gain_sums<T: Float>(g: &[T], gamma: &[T], xhat: &[T]) -> (T, T) {
    let (mut a, mut b) = ([T::ZERO; 8], [T::ZERO; 8]);
    let (mut gc, mut mc, mut xc) = (
        g.chunks_exact(8),
        gamma.chunks_exact(8),
        xhat.chunks_exact(8),
    );
    for ((gs, ms), xs) in (&mut gc).zip(&mut mc).zip(&mut xc) {
        let lanes = "chunks_exact(8) yields 8 values";
        let (gs, ms, xs): (&[T; 8], &[T; 8], &[T; 8]) = (
            gs.try_into().expect(lanes),
            ms.try_into().expect(lanes),
            xs.try_into().expect(lanes),
        );
        for l in 0..8 {
            let gh = gs[l] * ms[l];
            a[l] += gh;
            b[l] += gh * xs[l];
        }
    }
    let (mut ta, mut tb) = (T::ZERO, T::ZERO);
    for ((&gv, &mv), &xv) in gc
        .remainder()
        .iter()
        .zip(mc.remainder())
        .zip(xc.remainder())
    {
        let gh = gv * mv;
        ta += gh;
        tb += gh * xv;
    }
    (combine(&a) + ta, combine(&b) + tb)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalises_rows() {
        let x = Tensor::<f64>::from_vec(vec![1.0, 2.0, 3.0, 4.0, -2.0, 0.0, 2.0, 4.0], &[2, 4]);
        let (y, _) = layer_norm(&x, &Tensor::ones(&[4]), &Tensor::zeros(&[4]), 0.0);
        for r in 0..2 {
            let row = &y.data()[r * 4..(r + 1) * 4];
            let mean: f64 = row.iter().sum::<f64>() / 4.0;
            let var: f64 = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 4.0;
            assert!(mean.abs() < 1e-12 && (var - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn inference_kernel_gives_the_training_kernels_output_bit_for_bit() {
        // Large enough for the parallel path (> PARALLEL_MIN_ELEMENTS) and a ragged last block.
        for (rows, d) in [(3, 5), (700, 64), (1000, 48)] {
            let x = Tensor::<f32>::from_fn(&[rows, d], |i| ((i * 7919) % 101) as f32 / 25.0 - 2.0);
            let g = Tensor::from_fn(&[d], |i| 0.5 + i as f32 / d as f32);
            let b = Tensor::from_fn(&[d], |i| i as f32 / 10.0 - 1.0);
            let (y, saved) = layer_norm(&x, &g, &b, 1e-5);
            let y_inf = layer_norm_inference(&x, &g, &b, 1e-5);
            assert_eq!(y.data(), y_inf.data(), "{rows}×{d}");
            assert_eq!(saved.rstd.len(), rows);
        }
    }
}
