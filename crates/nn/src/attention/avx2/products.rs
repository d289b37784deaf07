//! The three products of a pair in the transposed layout: `Sᵀ = α K Qᵀ` with queries along
//! the lanes, and `α C B`, `α Cᵀ B` with each coefficient of a transposed block broadcast.

use std::arch::x86_64::*;

use super::transpose::transpose_queries;
use super::{BLOCK, MAX_KEYS, WIDTH, load, store, vectors};

/// `st[j·16 + l] = alpha · Σ_c k[j·k_stride + c] · q[l·q_stride + c]` for keys `j < nk`,
/// query lanes `l < nq` (`nq ≤ 16`; lanes up to the next multiple of eight get 0), `c < 16`,
/// the sum a chain of fused multiply-adds over `c` ascending from 0, as the generic
/// `small::a_bt` computes `alpha · Q Kᵀ`. `qt` is scratch for `Qᵀ` (a caller's buffer kept
/// from pair to pair: zeroing a fresh one each time costs as much as the transpose).
///
/// # Panics
/// If `nq` is 0 or above 16, `nk` above [`MAX_KEYS`], or a slice is too short.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub fn scores_t(
    q: &[f32],
    nq: usize,
    q_stride: usize,
    k: &[f32],
    nk: usize,
    k_stride: usize,
    alpha: f32,
    qt: &mut [f32; WIDTH * BLOCK],
    st: &mut [f32],
) {
    assert!(
        nk <= MAX_KEYS
            && k_stride >= WIDTH
            && (nk == 0 || k.len() >= (nk - 1) * k_stride + WIDTH)
            && st.len() >= nk * BLOCK,
        "scores_t: {nk} keys at stride {k_stride} in {} elements, {} outputs",
        k.len(),
        st.len()
    );
    transpose_queries(q, nq, q_stride, qt);
    let rows = Keys { k, k_stride, nk };
    if vectors(nq) == 1 {
        scores_vectors::<1>(qt, rows, alpha, st);
    } else {
        scores_vectors::<2>(qt, rows, alpha, st);
    }
}

/// The key rows of [`scores_t`] (bounds checked there).
#[derive(Clone, Copy)]
struct Keys<'a> {
    k: &'a [f32],
    k_stride: usize,
    nk: usize,
}

/// [`scores_t`] with `NV` vectors of query lanes: four keys at a time.
#[target_feature(enable = "avx2,fma")]
fn scores_vectors<const NV: usize>(
    qt: &[f32; WIDTH * BLOCK],
    keys: Keys<'_>,
    alpha: f32,
    st: &mut [f32],
) {
    let mut j = 0;
    while j + 4 <= keys.nk {
        scores_block::<4, NV>(qt, keys, j, alpha, st);
        j += 4;
    }
    while j < keys.nk {
        scores_block::<1, NV>(qt, keys, j, alpha, st);
        j += 1;
    }
}

/// Keys `j..j + R` of [`scores_t`].
#[inline]
#[target_feature(enable = "avx2,fma")]
fn scores_block<const R: usize, const NV: usize>(
    qt: &[f32; WIDTH * BLOCK],
    keys: Keys<'_>,
    j: usize,
    alpha: f32,
    st: &mut [f32],
) {
    assert!(j + R <= keys.nk && st.len() >= (j + R) * BLOCK);
    let mut acc = [[_mm256_setzero_ps(); NV]; R];
    for c in 0..WIDTH {
        // SAFETY: row c of `qt` holds lanes c·16..c·16 + 16, NV ≤ 2 vectors of them.
        let qv: [__m256; NV] = std::array::from_fn(|v| unsafe { load(qt, c * BLOCK + v * 8) });
        for (r, acc) in acc.iter_mut().enumerate() {
            // SAFETY: key j + r < nk, so its element c is inside `k` (checked by `scores_t`).
            let x = _mm256_set1_ps(unsafe { *keys.k.get_unchecked((j + r) * keys.k_stride + c) });
            for v in 0..NV {
                acc[v] = _mm256_fmadd_ps(x, qv[v], acc[v]);
            }
        }
    }
    let a = _mm256_set1_ps(alpha);
    for (r, acc) in acc.iter().enumerate() {
        for (v, &x) in acc.iter().enumerate() {
            // SAFETY: row j + r of `st` is inside it (checked above), lanes v·8..v·8 + 8 < 16.
            unsafe { store(st, (j + r) * BLOCK + v * 8, _mm256_mul_ps(a, x)) };
        }
    }
}

/// A transposed coefficient block: `C[i][j]` (query `i < nq`, key `j < nk`) at
/// `(i / 16)·nk·16 + j·16 + i mod 16`, sixteen query lanes a row, one block of rows per
/// sixteen queries.
#[derive(Clone, Copy)]
pub struct Transposed<'a> {
    /// The blocks.
    pub data: &'a [f32],
    /// Queries.
    pub nq: usize,
    /// Keys.
    pub nk: usize,
}

impl Transposed<'_> {
    /// Where `C[i][j]` is.
    #[inline(always)]
    pub fn at(&self, i: usize, j: usize) -> usize {
        (i / BLOCK) * self.nk * BLOCK + j * BLOCK + i % BLOCK
    }

    /// Checks that the blocks hold every coefficient.
    #[track_caller]
    fn check(&self, op: &str) {
        assert!(
            self.nk <= MAX_KEYS && self.data.len() >= self.nq.div_ceil(BLOCK) * self.nk * BLOCK,
            "{op}: {} coefficients for {} queries × {} keys",
            self.data.len(),
            self.nq,
            self.nk
        );
    }
}

/// `out[i·16 + c] = (alpha · Σ_j C[i][j] · b[j·b_stride + c]) · row_scale[i]` (the last
/// factor only when given) for `i < C.nq`, `j < C.nk`, `c < 16`, the sum a chain of fused
/// multiply-adds over `j` ascending, as the generic `small::c_b` computes `alpha · C B`
/// (`O = P V`, scaled by each row's `1/Σ`, and `dQ = scale · dS K`).
///
/// # Panics
/// If a slice is too short.
#[target_feature(enable = "avx2,fma")]
pub fn c_rows(
    coef: Transposed<'_>,
    b: &[f32],
    b_stride: usize,
    alpha: f32,
    row_scale: Option<&[f32]>,
    out: &mut [f32],
) {
    coef.check("c_rows");
    let (nq, nk) = (coef.nq, coef.nk);
    assert!(
        b_stride >= WIDTH
            && (nk == 0 || b.len() >= (nk - 1) * b_stride + WIDTH)
            && out.len() >= nq * WIDTH
            && row_scale.is_none_or(|s| s.len() >= nq),
        "c_rows: {nk} rows at stride {b_stride} in {} elements, {} outputs for {nq} rows",
        b.len(),
        out.len()
    );
    let mut i = 0;
    while i < nq {
        let r = (nq - i).min(4);
        let mut acc = [[_mm256_setzero_ps(); 2]; 4];
        for j in 0..nk {
            // SAFETY: row j < nk of `b` is inside it (checked above).
            let bv = unsafe { [load(b, j * b_stride), load(b, j * b_stride + 8)] };
            for (rr, acc) in acc.iter_mut().enumerate().take(r) {
                // SAFETY: query i + rr < nq and key j < nk are inside the blocks (checked).
                let x = _mm256_set1_ps(unsafe { *coef.data.get_unchecked(coef.at(i + rr, j)) });
                acc[0] = _mm256_fmadd_ps(x, bv[0], acc[0]);
                acc[1] = _mm256_fmadd_ps(x, bv[1], acc[1]);
            }
        }
        let a = _mm256_set1_ps(alpha);
        for (rr, acc) in acc.iter().enumerate().take(r) {
            let row = i + rr;
            let s = row_scale.map(|s| _mm256_set1_ps(s[row]));
            for (v, &x) in acc.iter().enumerate() {
                let y = _mm256_mul_ps(a, x);
                let y = s.map_or(y, |s| _mm256_mul_ps(y, s));
                // SAFETY: output row `row` < nq is inside `out` (checked above).
                unsafe { store(out, row * WIDTH + v * 8, y) };
            }
        }
        i += r;
    }
}

/// `out[j·16 + c] = alpha · Σ_i C[i][j] · b[i·b_stride + c]` for `j < C.nk`, `i < C.nq`,
/// `c < 16`, the sum a chain of fused multiply-adds over `i` ascending, as the generic
/// `small::c_b` computes `alpha · Cᵀ B` from `Cᵀ` (`dV = Pᵀ dO`, `dK = scale · dSᵀ Q`).
///
/// # Panics
/// If a slice is too short.
#[target_feature(enable = "avx2,fma")]
pub fn ct_rows(coef: Transposed<'_>, b: &[f32], b_stride: usize, alpha: f32, out: &mut [f32]) {
    coef.check("ct_rows");
    let (nq, nk) = (coef.nq, coef.nk);
    assert!(
        b_stride >= WIDTH
            && (nq == 0 || b.len() >= (nq - 1) * b_stride + WIDTH)
            && out.len() >= nk * WIDTH,
        "ct_rows: {nq} rows at stride {b_stride} in {} elements, {} outputs for {nk} rows",
        b.len(),
        out.len()
    );
    let mut j = 0;
    while j < nk {
        let r = (nk - j).min(4);
        let mut acc = [[_mm256_setzero_ps(); 2]; 4];
        for i in 0..nq {
            // SAFETY: row i < nq of `b` is inside it (checked above).
            let bv = unsafe { [load(b, i * b_stride), load(b, i * b_stride + 8)] };
            for (rr, acc) in acc.iter_mut().enumerate().take(r) {
                // SAFETY: query i < nq and key j + rr < nk are inside the blocks (checked).
                let x = _mm256_set1_ps(unsafe { *coef.data.get_unchecked(coef.at(i, j + rr)) });
                acc[0] = _mm256_fmadd_ps(x, bv[0], acc[0]);
                acc[1] = _mm256_fmadd_ps(x, bv[1], acc[1]);
            }
        }
        let a = _mm256_set1_ps(alpha);
        for (rr, acc) in acc.iter().enumerate().take(r) {
            for (v, &x) in acc.iter().enumerate() {
                // SAFETY: output row j + rr < nk is inside `out` (checked above).
                unsafe { store(out, (j + rr) * WIDTH + v * 8, _mm256_mul_ps(a, x)) };
            }
        }
        j += r;
    }
}

#[cfg(test)]
mod tests {
    use super::super::{available, testing::values};
    use super::*;

    fn close(got: f32, want: f64) -> bool {
        (got as f64 - want).abs() <= 1e-5 * (1.0 + want.abs())
    }

    #[test]
    fn scores_are_k_times_q_transposed() {
        if !available() {
            eprintln!("skipped: no AVX2 and FMA on this CPU");
            return;
        }
        for (nq, nk) in [(1, 1), (8, 8), (12, 12), (6, 16), (16, 5), (9, 3)] {
            let (q, k) = (values(nq * 64, 1), values(nk * 128, 2));
            let mut st = vec![f32::NAN; nk * BLOCK];
            let mut qt = [f32::NAN; WIDTH * BLOCK];
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            unsafe { scores_t(&q, nq, 64, &k, nk, 128, 0.25, &mut qt, &mut st) };
            for j in 0..nk {
                for i in 0..nq {
                    let want: f64 = (0..WIDTH)
                        .map(|c| q[i * 64 + c] as f64 * k[j * 128 + c] as f64)
                        .sum();
                    assert!(
                        close(st[j * BLOCK + i], 0.25 * want),
                        "{nq}×{nk} ({i}, {j})"
                    );
                }
            }
        }
    }

    #[test]
    fn products_match_the_definition() {
        if !available() {
            eprintln!("skipped: no AVX2 and FMA on this CPU");
            return;
        }
        for (nq, nk) in [
            (1usize, 1usize),
            (8, 8),
            (12, 12),
            (6, 16),
            (21, 5),
            (35, 16),
        ] {
            let coef = values(nq.div_ceil(BLOCK) * nk * BLOCK, 3);
            let c = Transposed {
                data: &coef,
                nq,
                nk,
            };
            let (bk, bq) = (values(nk * 40, 4), values(nq * 40, 5));
            let scale = values(nq, 6);
            let (mut o, mut ot) = (vec![0.0; nq * WIDTH], vec![0.0; nk * WIDTH]);
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            unsafe {
                c_rows(c, &bk, 40, 2.0, Some(&scale), &mut o);
                ct_rows(c, &bq, 40, 0.5, &mut ot);
            }
            for col in 0..WIDTH {
                for i in 0..nq {
                    let want: f64 = (0..nk)
                        .map(|j| coef[c.at(i, j)] as f64 * bk[j * 40 + col] as f64)
                        .sum();
                    let want = 2.0 * want * scale[i] as f64;
                    assert!(
                        close(o[i * WIDTH + col], want),
                        "c_rows {nq}×{nk} ({i}, {col})"
                    );
                }
                for j in 0..nk {
                    let want: f64 = (0..nq)
                        .map(|i| coef[c.at(i, j)] as f64 * bq[i * 40 + col] as f64)
                        .sum();
                    assert!(
                        close(ot[j * WIDTH + col], 0.5 * want),
                        "ct_rows {nq}×{nk} ({j}, {col})"
                    );
                }
            }
        }
    }
}
