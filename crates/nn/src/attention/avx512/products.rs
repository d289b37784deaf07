//! The four products of a pair on 16-wide heads: `α A Bᵀ` from `Kᵀ` panels, and `α C B`,
//! `α Cᵀ B` with broadcast coefficients.

use std::arch::x86_64::*;

use super::{MAX_KEYS, WIDTH, lanes};

/// `out[i·n + j] = alpha · Σ_c a[i·stride + c] · b[j][c]` for `i < rows`, `j < n ≤ 64`,
/// `c < 16`, with `b` given as [`super::transpose_panels`]' panels.
///
/// # Panics
/// If a slice is too short for the shapes.
#[target_feature(enable = "avx512f")]
pub fn a_bt(
    a: &[f32],
    rows: usize,
    stride: usize,
    panels: &[f32],
    n: usize,
    alpha: f32,
    out: &mut [f32],
) {
    assert!(n <= MAX_KEYS, "a_bt: {n} keys > {MAX_KEYS}");
    assert!(rows == 0 || a.len() >= (rows - 1) * stride + WIDTH);
    assert!(panels.len() >= n.div_ceil(WIDTH) * WIDTH * WIDTH);
    assert!(out.len() >= rows * n);
    match n.div_ceil(WIDTH) {
        0 => {}
        1 => a_bt_panels::<1>(a, rows, stride, panels, n, alpha, out),
        2 => a_bt_panels::<2>(a, rows, stride, panels, n, alpha, out),
        3 => a_bt_panels::<3>(a, rows, stride, panels, n, alpha, out),
        _ => a_bt_panels::<4>(a, rows, stride, panels, n, alpha, out),
    }
}

/// [`a_bt`] with `NP` panels: `R` rows × `NP` vectors of accumulators.
#[target_feature(enable = "avx512f")]
fn a_bt_panels<const NP: usize>(
    a: &[f32],
    rows: usize,
    stride: usize,
    panels: &[f32],
    n: usize,
    alpha: f32,
    out: &mut [f32],
) {
    let mut i = 0;
    while i + 4 <= rows {
        a_bt_block::<4, NP>(a, i, stride, panels, n, alpha, out);
        i += 4;
    }
    while i < rows {
        a_bt_block::<1, NP>(a, i, stride, panels, n, alpha, out);
        i += 1;
    }
}

/// Rows `i..i + R` of [`a_bt`] with `NP` panels.
///
/// # Panics
/// If `n` does not need exactly `NP` panels or `out` is too short (checked here, so the
/// function is sound whoever calls it: a few compares a block of `R·NP` vector products).
#[inline]
#[target_feature(enable = "avx512f")]
fn a_bt_block<const R: usize, const NP: usize>(
    a: &[f32],
    i: usize,
    stride: usize,
    panels: &[f32],
    n: usize,
    alpha: f32,
    out: &mut [f32],
) {
    assert!(
        n > (NP - 1) * WIDTH && n <= NP * WIDTH && out.len() >= (i + R) * n,
        "a_bt_block: {n} keys for {NP} panels, {} outputs for rows {i}..{}",
        out.len(),
        i + R
    );
    let acc = dot_block::<R, NP>(a, i, stride, panels);
    let scale = _mm512_set1_ps(alpha);
    for (r, acc) in acc.iter().enumerate() {
        for (p, &v) in acc.iter().enumerate() {
            let m = lanes(n - p * WIDTH);
            // SAFETY: the masked lanes are columns < n of row i + r, inside `out`.
            unsafe {
                _mm512_mask_storeu_ps(
                    out.as_mut_ptr().add((i + r) * n + p * WIDTH),
                    m,
                    _mm512_mul_ps(scale, v),
                )
            };
        }
    }
}

/// `Σ_c a[(i + r)·stride + c] · panel_p[c]` for `r < R`, `p < NP`: `R` rows of `A Bᵀ`, left
/// in registers.
///
/// # Panics
/// If `a` does not hold rows `i..i + R` or `panels` `NP` panels (checked here).
#[inline]
#[target_feature(enable = "avx512f")]
pub(super) fn dot_block<const R: usize, const NP: usize>(
    a: &[f32],
    i: usize,
    stride: usize,
    panels: &[f32],
) -> [[__m512; NP]; R] {
    assert!(
        R > 0 && a.len() >= (i + R - 1) * stride + WIDTH && panels.len() >= NP * WIDTH * WIDTH,
        "dot_block: {} elements for rows {i}..{} at stride {stride}, {} for {NP} panels",
        a.len(),
        i + R,
        panels.len()
    );
    let mut acc = [[_mm512_setzero_ps(); NP]; R];
    let (ap, bp) = (a.as_ptr(), panels.as_ptr());
    for c in 0..WIDTH {
        // SAFETY: panel p's row c is inside `panels`; row i + r's element c inside `a`.
        let b: [__m512; NP] = std::array::from_fn(|p| unsafe {
            _mm512_loadu_ps(bp.add(p * WIDTH * WIDTH + c * WIDTH))
        });
        for (r, acc) in acc.iter_mut().enumerate() {
            let x = _mm512_set1_ps(unsafe { *ap.add((i + r) * stride + c) });
            for p in 0..NP {
                acc[p] = _mm512_fmadd_ps(x, b[p], acc[p]);
            }
        }
    }
    acc
}

/// `out[i·16 + c] = alpha · Σ_j coef[i·n + j] · b[j·stride + c]` for `i < rows`, `j < n`,
/// `c < 16`.
///
/// # Panics
/// If a slice is too short for the shapes.
#[target_feature(enable = "avx512f")]
pub fn c_b(
    coef: &[f32],
    rows: usize,
    (b, n, stride): (&[f32], usize, usize),
    alpha: f32,
    out: &mut [f32],
) {
    assert!(
        coef.len() >= rows * n,
        "c_b: {} coefficients for {rows}×{n}",
        coef.len()
    );
    coef_b(coef, (n, 1), rows, (b, n, stride), alpha, out);
}

/// `out[i·16 + c] = alpha · Σ_j coef[j·rows + i] · b[j·stride + c]`: [`c_b`] with the
/// coefficients transposed (`Pᵀ dO`, `dSᵀ Q` read `P` and `dS` as they are).
///
/// # Panics
/// If a slice is too short for the shapes.
#[target_feature(enable = "avx512f")]
pub fn ct_b(
    coef: &[f32],
    rows: usize,
    (b, n, stride): (&[f32], usize, usize),
    alpha: f32,
    out: &mut [f32],
) {
    assert!(
        coef.len() >= rows * n,
        "ct_b: {} coefficients for {n}×{rows}",
        coef.len()
    );
    coef_b(coef, (1, rows), rows, (b, n, stride), alpha, out);
}

/// The product behind [`c_b`] and [`ct_b`]: coefficient `(i, j)` at `coef[i·ri + j·rj]`.
#[target_feature(enable = "avx512f")]
fn coef_b(
    coef: &[f32],
    (ri, rj): (usize, usize),
    rows: usize,
    (b, n, stride): (&[f32], usize, usize),
    alpha: f32,
    out: &mut [f32],
) {
    assert!(n == 0 || b.len() >= (n - 1) * stride + WIDTH);
    assert!(out.len() >= rows * WIDTH);
    let mut i = 0;
    while i + 8 <= rows {
        coef_b_block::<8>(coef, (ri, rj), i, (b, n, stride), alpha, out);
        i += 8;
    }
    if i + 4 <= rows {
        coef_b_block::<4>(coef, (ri, rj), i, (b, n, stride), alpha, out);
        i += 4;
    }
    while i < rows {
        coef_b_block::<1>(coef, (ri, rj), i, (b, n, stride), alpha, out);
        i += 1;
    }
}

/// Output rows `i..i + R` of [`coef_b`].
///
/// # Panics
/// If a slice does not hold what rows `i..i + R` read or write (checked here).
#[inline]
#[target_feature(enable = "avx512f")]
fn coef_b_block<const R: usize>(
    coef: &[f32],
    (ri, rj): (usize, usize),
    i: usize,
    (b, n, stride): (&[f32], usize, usize),
    alpha: f32,
    out: &mut [f32],
) {
    assert!(
        out.len() >= (i + R) * WIDTH
            && (n == 0
                || (b.len() >= (n - 1) * stride + WIDTH
                    && coef.len() > (i + R - 1) * ri + (n - 1) * rj)),
        "coef_b_block: slices too short for rows {i}..{} of {n} terms",
        i + R
    );
    let mut acc = [_mm512_setzero_ps(); R];
    let (cp, bp) = (coef.as_ptr(), b.as_ptr());
    for j in 0..n {
        // SAFETY: row j of `b` and coefficient (i + r, j) are inside their slices.
        let row = unsafe { _mm512_loadu_ps(bp.add(j * stride)) };
        for (r, acc) in acc.iter_mut().enumerate() {
            let x = _mm512_set1_ps(unsafe { *cp.add((i + r) * ri + j * rj) });
            *acc = _mm512_fmadd_ps(x, row, *acc);
        }
    }
    let scale = _mm512_set1_ps(alpha);
    for (r, &v) in acc.iter().enumerate() {
        // SAFETY: output row i + r (16 elements) is inside `out`.
        unsafe {
            _mm512_storeu_ps(
                out.as_mut_ptr().add((i + r) * WIDTH),
                _mm512_mul_ps(scale, v),
            )
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::attention::avx512::testing::{close, values};
    use crate::attention::avx512::{available, transpose_panels};

    #[test]
    fn products_match_their_definitions() {
        if !available() {
            eprintln!("skipped: no AVX-512F on this CPU");
            return;
        }
        for (rows, n, stride) in [
            (1, 1, 16),
            (5, 3, 16),
            (8, 8, 64),
            (12, 12, 128),
            (64, 64, 48),
            (9, 33, 16),
        ] {
            let (a, b) = (values(rows * stride, 2), values(n * stride, 3));
            let mut panels = vec![0.0; n.div_ceil(WIDTH) * 256];
            unsafe { transpose_panels(&b, n, stride, &mut panels) };
            let mut s = vec![0.0; rows * n];
            unsafe { a_bt(&a, rows, stride, &panels, n, 0.5, &mut s) };
            for i in 0..rows {
                for j in 0..n {
                    let want: f64 = (0..WIDTH)
                        .map(|c| a[i * stride + c] as f64 * b[j * stride + c] as f64)
                        .sum();
                    assert!(
                        close(s[i * n + j], 0.5 * want),
                        "a_bt {rows}×{n} ({i}, {j})"
                    );
                }
            }
            let coef = values(rows * n, 4);
            let mut o = vec![0.0; rows * WIDTH];
            unsafe { c_b(&coef, rows, (&b, n, stride), 2.0, &mut o) };
            let mut ot = vec![0.0; n * WIDTH];
            unsafe { ct_b(&coef, n, (&a, rows, stride), 0.25, &mut ot) };
            for i in 0..rows {
                for c in 0..WIDTH {
                    let want: f64 = (0..n)
                        .map(|j| coef[i * n + j] as f64 * b[j * stride + c] as f64)
                        .sum();
                    assert!(
                        close(o[i * WIDTH + c], 2.0 * want),
                        "c_b {rows}×{n} ({i}, {c})"
                    );
                }
            }
            for j in 0..n {
                for c in 0..WIDTH {
                    let want: f64 = (0..rows)
                        .map(|i| coef[i * n + j] as f64 * a[i * stride + c] as f64)
                        .sum();
                    assert!(
                        close(ot[j * WIDTH + c], 0.25 * want),
                        "ct_b {rows}×{n} ({j}, {c})"
                    );
                }
            }
        }
    }
}
