//! Numerically stable softmax and log-softmax along one axis, with their backward rules.
//!
//! A logit of `-inf` is a masked entry: it gets probability 0. A row whose every entry is
//! masked yields zeros (not NaN) and passes no gradient.

use rayon::prelude::*;

use super::PARALLEL_MIN_ELEMENTS;
use crate::element::Float;
use crate::shape::split_at_axis;
use crate::tensor::Tensor;

/// Visits every row along `axis` (strided by the inner size) and lets `f` fill the output row
/// from the input row(s). Rows are gathered into contiguous scratch so `f` sees slices.
fn for_each_row<T: Float>(
    shape: &[usize],
    axis: usize,
    inputs: &[&[T]],
    f: impl Fn(&[&[T]], &mut [T]) + Sync,
) -> Vec<T> {
    let (outer, len, inner) = split_at_axis(shape, axis);
    let total = outer * len * inner;
    let mut out = vec![T::ZERO; total];
    if total == 0 {
        return out;
    }
    if inner == 1 {
        let run = |(r, dst): (usize, &mut [T])| {
            let rows: Vec<&[T]> = inputs.iter().map(|x| &x[r * len..(r + 1) * len]).collect();
            f(&rows, dst);
        };
        if total >= PARALLEL_MIN_ELEMENTS {
            out.par_chunks_mut(len).enumerate().for_each(run);
        } else {
            out.chunks_mut(len).enumerate().for_each(run);
        }
        return out;
    }
    let mut gathered: Vec<Vec<T>> = vec![vec![T::ZERO; len]; inputs.len()];
    let mut row_out = vec![T::ZERO; len];
    for o in 0..outer {
        for i in 0..inner {
            let base = o * len * inner + i;
            for (g, x) in gathered.iter_mut().zip(inputs) {
                for (j, v) in g.iter_mut().enumerate() {
                    *v = x[base + j * inner];
                }
            }
            let rows: Vec<&[T]> = gathered.iter().map(|g| g.as_slice()).collect();
            f(&rows, &mut row_out);
            for (j, &v) in row_out.iter().enumerate() {
                out[base + j * inner] = v;
            }
        }
    }
    out
}

/// Row maximum, or `None` when every entry is `-inf` (a fully masked row).
#[inline]
fn row_max<T: Float>(row: &[T]) -> Option<T> {
    let m = row.iter().copied().fold(T::NEG_INFINITY, T::max);
    (m > T::NEG_INFINITY).then_some(m)
}

/// Softmax along `axis`.
pub fn softmax<T: Float>(x: &Tensor<T>, axis: usize) -> Tensor<T> {
    let out = for_each_row(x.shape(), axis, &[x.data()], |rows, dst| {
        let row = rows[0];
        let Some(m) = row_max(row) else {
            dst.fill(T::ZERO);
            return;
        };
        for (d, &v) in dst.iter_mut().zip(row) {
            *d = v - m;
        }
        T::exp_slice(dst);
        let inv = T::ONE / crate::kernels::reduce::sum_slice(dst);
        dst.iter_mut().for_each(|d| *d *= inv);
    });
    Tensor::from_vec(out, x.shape())
}

/// Log-softmax along `axis`; masked entries give `-inf`, fully masked rows give zeros.
pub fn log_softmax<T: Float>(x: &Tensor<T>, axis: usize) -> Tensor<T> {
    let out = for_each_row(x.shape(), axis, &[x.data()], |rows, dst| {
        let row = rows[0];
        let Some(m) = row_max(row) else {
            dst.fill(T::ZERO);
            return;
        };
        let sum: T = row.iter().map(|&v| (v - m).exp()).sum();
        let lse = m + sum.ln();
        for (d, &v) in dst.iter_mut().zip(row) {
            *d = v - lse;
        }
    });
    Tensor::from_vec(out, x.shape())
}

/// Gradient of softmax: `dx = y ⊙ (g − Σ g ⊙ y)` with `y` the saved output.
pub fn softmax_backward<T: Float>(y: &Tensor<T>, g: &Tensor<T>, axis: usize) -> Tensor<T> {
    let out = for_each_row(y.shape(), axis, &[y.data(), g.data()], |rows, dst| {
        let (y, g) = (rows[0], rows[1]);
        let dot: T = y.iter().zip(g).map(|(&y, &g)| y * g).sum();
        for ((d, &y), &g) in dst.iter_mut().zip(y).zip(g) {
            *d = y * (g - dot);
        }
    });
    Tensor::from_vec(out, y.shape())
}

/// Gradient of log-softmax: `dx = g − softmax ⊙ Σ g`, zero at masked entries and on fully
/// masked rows. `x` is the input (to find masked entries), `y` the saved output.
pub fn log_softmax_backward<T: Float>(
    x: &Tensor<T>,
    y: &Tensor<T>,
    g: &Tensor<T>,
    axis: usize,
) -> Tensor<T> {
    let out = for_each_row(
        y.shape(),
        axis,
        &[x.data(), y.data(), g.data()],
        |rows, dst| {
            let (x, y, g) = (rows[0], rows[1], rows[2]);
            if row_max(x).is_none() {
                dst.fill(T::ZERO);
                return;
            }
            let total: T = g
                .iter()
                .zip(x)
                .filter(|&(_, &x)| x > T::NEG_INFINITY)
                .map(|(&g, _)| g)
                .sum();
            for (((d, &x), &y), &g) in dst.iter_mut().zip(x).zip(y).zip(g) {
                *d = if x > T::NEG_INFINITY {
                    g - y.exp() * total
                } else {
                    T::ZERO
                };
            }
        },
    );
    Tensor::from_vec(out, y.shape())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_sum_to_one_and_masked_rows_are_zero() {
        let x = Tensor::<f64>::from_vec(
            vec![
                1.0,
                2.0,
                3.0,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ],
            &[2, 3],
        );
        let y = softmax(&x, 1);
        let s: f64 = y.data()[..3].iter().sum();
        assert!((s - 1.0).abs() < 1e-12);
        assert_eq!(&y.data()[3..], &[0.0, 0.0, 0.0]);
        let l = log_softmax(&x, 1);
        assert!(l.all_finite());
        assert_eq!(&l.data()[3..], &[0.0, 0.0, 0.0]);
    }

    #[test]
    fn large_logits_do_not_overflow() {
        let x = Tensor::<f32>::from_vec(vec![1000.0, 1001.0], &[2]);
        let y = softmax(&x, 0);
        assert!(y.all_finite());
        assert!((y.data()[1] - 0.7310586).abs() < 1e-6);
    }

    #[test]
    fn strided_axis_matches_last_axis() {
        let x = Tensor::<f64>::from_fn(&[3, 4], |i| (i as f64 * 0.7).sin());
        let y0 = softmax(&x, 0);
        for j in 0..4 {
            let col: Vec<f64> = (0..3).map(|i| x.at(&[i, j])).collect();
            let m = col.iter().cloned().fold(f64::MIN, f64::max);
            let z: f64 = col.iter().map(|v| (v - m).exp()).sum();
            for (i, v) in col.iter().enumerate() {
                assert!((y0.at(&[i, j]) - (v - m).exp() / z).abs() < 1e-12);
            }
        }
    }
}
