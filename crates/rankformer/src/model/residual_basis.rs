//! `model.residual_basis`: each mode's residual to the trajectory base as `r` coefficients
//! per axis of a fixed smooth basis over the predicted frames, instead of one free value per
//! frame and axis (the low-rank output space of EigenTrajectory / SingularTrajectory, in a
//! data-free form: polynomials, not an SVD of the training futures).
//!
//! The basis spans `τ, τ², …, τ^r` with `τ = (t + 1) / T_pred` for the predicted frames
//! `t = 0 … T_pred − 1`, so every residual vanishes at the last observed frame (`τ = 0`):
//! a path starts where the agent is. Its vectors are orthogonalised over the predicted
//! frames (Gram–Schmidt) and scaled to `√(T_pred / r)`, so that coefficients of unit size
//! give residuals of unit size per frame on average, as the free head's outputs do.

use autograd::{Float, Tensor, Var};
use nn::Binding;

use crate::config::ModelConfig;

/// The `[M, K, T_pred, 2]` residual paths of `M` agents from their modes' outputs (`M·K`
/// rows of [`ModelConfig::residual_width`] values): expanded in the basis under
/// `model.residual_basis`, else the outputs themselves, one value per frame and axis.
pub(crate) fn residual_paths<T: Float>(
    cfg: &ModelConfig,
    p: &Binding<T>,
    outputs: &Var<T>,
    m: usize,
) -> Var<T> {
    let (k, pred) = (cfg.k, cfg.pred);
    let paths = if cfg.residual_basis > 0 {
        expand(p, &outputs.reshape(&[m * k, cfg.residual_width()]), pred)
    } else {
        outputs.clone()
    };
    paths.reshape(&[m, k, pred, 2])
}

/// `[r, T_pred]`: the basis's vectors over the predicted frames, in `f64`.
///
/// # Panics
/// If `r` is 0 or more than `pred` (`ModelConfig::validate` rules both out).
#[track_caller]
pub fn polynomial_basis(r: usize, pred: usize) -> Vec<Vec<f64>> {
    assert!(
        r >= 1 && r <= pred,
        "polynomial_basis: {r} vectors over {pred} frames (need 1 ≤ r ≤ T_pred)"
    );
    let tau: Vec<f64> = (0..pred).map(|t| (t + 1) as f64 / pred as f64).collect();
    let mut basis: Vec<Vec<f64>> = Vec::with_capacity(r);
    for degree in 1..=r {
        let mut v: Vec<f64> = tau.iter().map(|x| x.powi(degree as i32)).collect();
        // Twice, for vectors orthogonal to rounding (the monomials are nearly collinear).
        for _ in 0..2 {
            for u in &basis {
                let dot: f64 = v.iter().zip(u).map(|(a, b)| a * b).sum();
                v.iter_mut().zip(u).for_each(|(a, b)| *a -= dot * b);
            }
        }
        let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        v.iter_mut().for_each(|a| *a /= norm);
        basis.push(v);
    }
    let scale = (pred as f64 / r as f64).sqrt();
    for v in &mut basis {
        v.iter_mut().for_each(|a| *a *= scale);
    }
    basis
}

/// `[2·r, 2·T_pred]`: the basis acting on both axes, coefficient `(j, axis)` at row
/// `2·j + axis`, frame `(t, axis)` at column `2·t + axis` (the layout of a path's values).
fn both_axes<T: Float>(r: usize, pred: usize) -> Tensor<T> {
    let basis = polynomial_basis(r, pred);
    Tensor::from_fn(&[2 * r, 2 * pred], |f| {
        let (row, col) = (f / (2 * pred), f % (2 * pred));
        if row % 2 == col % 2 {
            T::from_f64(basis[row / 2][col / 2])
        } else {
            T::zero()
        }
    })
}

/// The residuals `[rows, 2·T_pred]` (frame-major, axis-minor) of coefficients `[rows, 2·r]`.
#[track_caller]
pub(crate) fn expand<T: Float>(p: &Binding<T>, coefficients: &Var<T>, pred: usize) -> Var<T> {
    let shape = coefficients.shape();
    assert!(
        shape.len() == 2 && shape[1].is_multiple_of(2) && shape[1] > 0,
        "residual_basis::expand: coefficients of shape {shape:?}, expected [rows, 2·r]"
    );
    coefficients.matmul(&p.constant(both_axes(shape[1] / 2, pred)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_basis_is_orthogonal_scaled_and_vanishes_before_the_first_frame() {
        for (r, pred) in [(1, 12), (3, 12), (4, 12), (5, 8), (12, 12)] {
            let b = polynomial_basis(r, pred);
            let scale = pred as f64 / r as f64;
            for (i, u) in b.iter().enumerate() {
                for (j, v) in b.iter().enumerate() {
                    let dot: f64 = u.iter().zip(v).map(|(a, b)| a * b).sum();
                    let want = if i == j { scale } else { 0.0 };
                    assert!((dot - want).abs() < 1e-9, "r {r}: <b{i}, b{j}> = {dot}");
                }
            }
        }
    }

    /// Any polynomial of degree 1..=r in τ (no constant term) is reproduced exactly, and a
    /// constant offset is not in the span.
    #[test]
    fn the_basis_spans_the_polynomials_through_the_origin() {
        let (r, pred) = (3, 12);
        let b = polynomial_basis(r, pred);
        let project = |f: &[f64]| -> Vec<f64> {
            let mut out = vec![0.0; pred];
            for u in &b {
                let norm2: f64 = u.iter().map(|a| a * a).sum();
                let c: f64 = u.iter().zip(f).map(|(a, b)| a * b).sum::<f64>() / norm2;
                out.iter_mut().zip(u).for_each(|(o, a)| *o += c * a);
            }
            out
        };
        let tau = |t: usize| (t + 1) as f64 / pred as f64;
        let cubic: Vec<f64> = (0..pred)
            .map(|t| 0.7 * tau(t) - 2.0 * tau(t).powi(2) + 1.3 * tau(t).powi(3))
            .collect();
        for (a, b) in project(&cubic).iter().zip(&cubic) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
        let constant = vec![1.0; pred];
        let err: f64 = project(&constant)
            .iter()
            .zip(&constant)
            .map(|(a, b)| (a - b).abs())
            .sum();
        assert!(
            err > 0.1,
            "a constant is not a residual that starts at 0: {err}"
        );
    }

    #[test]
    fn both_axes_keep_the_axes_apart() {
        let m = both_axes::<f64>(2, 3);
        assert_eq!(m.shape(), &[4, 6]);
        let b = polynomial_basis(2, 3);
        let d = m.data();
        // Coefficient (j = 1, y) drives only the y values.
        for col in 0..6 {
            let want = if col % 2 == 1 { b[1][col / 2] } else { 0.0 };
            assert_eq!(d[3 * 6 + col], want);
        }
    }
}
