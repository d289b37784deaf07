//! `QKᵀ` with the softmax in its epilogue (forward numerators and statistics, backward's
//! recomputed probabilities), and the exp they share with autograd bit for bit.

use std::arch::x86_64::*;

use super::products::dot_block;
use super::{MAX_KEYS, WIDTH, lanes};

/// `e^v` per lane: the operations of autograd's `f32` exp (Cephes: `2^n · e^r`, degree-5
/// polynomial, fused multiply-adds) in the same order, so the same results bit for bit.
#[inline]
#[target_feature(enable = "avx512f")]
fn exp16(v: __m512) -> __m512 {
    const LO: f32 = -87.336_55;
    const HI: f32 = 88.722_83;
    const SHIFTER: f32 = 12_582_912.0;
    let set = |x: f32| _mm512_set1_ps(x);
    let c = _mm512_min_ps(_mm512_max_ps(v, set(LO)), set(HI));
    let k = _mm512_fmadd_ps(c, set(std::f32::consts::LOG2_E), set(SHIFTER));
    let n = _mm512_sub_ps(k, set(SHIFTER));
    let r = _mm512_fmadd_ps(
        n,
        set(2.121_944_4e-4),
        _mm512_fmadd_ps(n, set(-0.693_359_4), c),
    );
    let r2 = _mm512_mul_ps(r, r);
    let mut p = set(1.987_569_1e-4);
    for coef in [
        1.398_199_9e-3,
        8.333_452e-3,
        4.166_579_6e-2,
        1.666_666_5e-1,
        0.5,
    ] {
        p = _mm512_fmadd_ps(p, r, set(coef));
    }
    let e = _mm512_add_ps(_mm512_fmadd_ps(p, r2, r), set(1.0));
    let bits = _mm512_sub_epi32(_mm512_castps_si512(k), _mm512_set1_epi32(0x4B40_0000));
    let bits = _mm512_slli_epi32::<23>(_mm512_add_epi32(bits, _mm512_set1_epi32(127)));
    let y = _mm512_mul_ps(e, _mm512_castsi512_ps(bits));
    let y = _mm512_mask_mov_ps(y, _mm512_cmp_ps_mask::<_CMP_LT_OQ>(v, set(LO)), set(0.0));
    let y = _mm512_mask_mov_ps(
        y,
        _mm512_cmp_ps_mask::<_CMP_GT_OQ>(v, set(HI)),
        set(f32::INFINITY),
    );
    _mm512_mask_mov_ps(y, _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(v, v), v)
}

/// The sum of the 16 lanes, halving the width each step (lane `l` plus lane `l + w` for
/// `w = 8, 4, 2, 1`): the order of the generic row sum.
#[inline]
#[target_feature(enable = "avx512f")]
fn sum16(v: __m512) -> f32 {
    let v = _mm512_add_ps(v, _mm512_shuffle_f32x4::<0b01_00_11_10>(v, v));
    let v = _mm512_add_ps(v, _mm512_shuffle_f32x4::<0b10_11_00_01>(v, v));
    let v = _mm512_add_ps(v, _mm512_permute_ps::<0b01_00_11_10>(v));
    let v = _mm512_add_ps(v, _mm512_permute_ps::<0b10_11_00_01>(v));
    _mm512_cvtss_f32(v)
}

/// What the fused score kernels add to `α Q Kᵀ`: the pair's bias block (`[rows, n]`,
/// contiguous) if any, and the keys excluded for every row (bit `j` = key `j`).
#[derive(Clone, Copy)]
pub struct ScoreTerms<'a> {
    /// `1/√d_head`.
    pub alpha: f32,
    /// The pair's `[rows, n]` bias block.
    pub bias: Option<&'a [f32]>,
    /// Keys no query may attend to.
    pub excluded: u64,
}

/// Row `i`'s scores from its accumulators: `α·acc + bias`, lanes past `n` or excluded set to
/// `-inf`; and the mask of lanes inside the row per vector.
///
/// # Panics
/// If `n` does not need exactly `NP` vectors or the bias does not hold row `i` (checked
/// here: the masks below are only inside the row when `n` fits `NP`).
#[inline]
#[target_feature(enable = "avx512f")]
fn score_row<const NP: usize>(
    acc: &[__m512; NP],
    i: usize,
    n: usize,
    terms: &ScoreTerms<'_>,
) -> ([__m512; NP], [__mmask16; NP]) {
    assert!(
        n > (NP - 1) * WIDTH
            && n <= NP * WIDTH
            && terms.bias.is_none_or(|b| b.len() >= (i + 1) * n),
        "score_row: {n} keys for {NP} vectors, or a bias without row {i}"
    );
    let alpha = _mm512_set1_ps(terms.alpha);
    let mut x = [_mm512_setzero_ps(); NP];
    let mut inside = [0 as __mmask16; NP];
    for p in 0..NP {
        inside[p] = lanes(n - p * WIDTH);
        let keep = inside[p] & !((terms.excluded >> (p * WIDTH)) as __mmask16);
        let mut v = _mm512_mul_ps(alpha, acc[p]);
        if let Some(bias) = terms.bias {
            // SAFETY: the lanes of `inside[p]` are columns < n of row i (checked above).
            let b =
                unsafe { _mm512_maskz_loadu_ps(inside[p], bias.as_ptr().add(i * n + p * WIDTH)) };
            v = _mm512_add_ps(v, b);
        }
        x[p] = _mm512_mask_mov_ps(_mm512_set1_ps(f32::NEG_INFINITY), keep, v);
    }
    (x, inside)
}

/// Checks the fused kernels' slice lengths.
#[track_caller]
fn check_fused(
    a: &[f32],
    rows: usize,
    stride: usize,
    panels: &[f32],
    n: usize,
    terms: &ScoreTerms<'_>,
) {
    assert!(
        (1..=MAX_KEYS).contains(&n),
        "fused scores: {n} keys outside 1..={MAX_KEYS}"
    );
    assert!(rows == 0 || a.len() >= (rows - 1) * stride + WIDTH);
    assert!(panels.len() >= n.div_ceil(WIDTH) * WIDTH * WIDTH);
    assert!(terms.bias.is_none_or(|b| b.len() >= rows * n));
}

/// Forward, fused: per row of `S = α Q Kᵀ + bias` (keys in `terms.excluded` removed) the
/// maximum `m`, `out` row = `e^(S − m)` and `stats[2i..2i+2] = (m, 1/Σ)`; a row with every
/// key excluded becomes zeros with `(-inf, 0)`. The scores never leave registers. `Kᵀ` is
/// given as [`super::transpose_panels`]' panels.
///
/// # Panics
/// If a slice is too short for the shapes.
#[target_feature(enable = "avx512f")]
pub fn scores_softmax(
    (a, rows, stride): (&[f32], usize, usize),
    (panels, n): (&[f32], usize),
    terms: &ScoreTerms<'_>,
    out: &mut [f32],
    stats: &mut [f32],
) {
    check_fused(a, rows, stride, panels, n, terms);
    assert!(out.len() >= rows * n && stats.len() >= 2 * rows);
    match n.div_ceil(WIDTH) {
        1 => softmax_panels::<1>((a, rows, stride), panels, n, terms, out, stats),
        2 => softmax_panels::<2>((a, rows, stride), panels, n, terms, out, stats),
        3 => softmax_panels::<3>((a, rows, stride), panels, n, terms, out, stats),
        _ => softmax_panels::<4>((a, rows, stride), panels, n, terms, out, stats),
    }
}

/// [`scores_softmax`] with `NP` panels.
#[target_feature(enable = "avx512f")]
fn softmax_panels<const NP: usize>(
    a: (&[f32], usize, usize),
    panels: &[f32],
    n: usize,
    terms: &ScoreTerms<'_>,
    out: &mut [f32],
    stats: &mut [f32],
) {
    each_score_row::<NP>(a, panels, |acc, i| {
        softmax_row::<NP>(acc, i, n, terms, out, stats)
    });
}

/// Calls `row(accumulators, i)` for every row `i` of `A Bᵀ` (with `NP` panels), computing
/// four rows at a time.
#[inline]
#[target_feature(enable = "avx512f")]
fn each_score_row<const NP: usize>(
    (a, rows, stride): (&[f32], usize, usize),
    panels: &[f32],
    mut row: impl FnMut(&[__m512; NP], usize),
) {
    let mut i = 0;
    while i < rows {
        if i + 4 <= rows {
            let acc = dot_block::<4, NP>(a, i, stride, panels);
            for (r, acc) in acc.iter().enumerate() {
                row(acc, i + r);
            }
            i += 4;
        } else {
            let acc = dot_block::<1, NP>(a, i, stride, panels);
            row(&acc[0], i);
            i += 1;
        }
    }
}

/// One row of [`scores_softmax`] from its accumulators.
///
/// # Panics
/// As [`score_row`], or if `out` has no row `i` (checked here).
#[inline]
#[target_feature(enable = "avx512f")]
fn softmax_row<const NP: usize>(
    acc: &[__m512; NP],
    i: usize,
    n: usize,
    terms: &ScoreTerms<'_>,
    out: &mut [f32],
    stats: &mut [f32],
) {
    let (x, inside) = score_row::<NP>(acc, i, n, terms);
    assert!(
        out.len() >= (i + 1) * n,
        "softmax_row: no row {i} in the output"
    );
    let mut m = x[0];
    for v in &x[1..] {
        m = _mm512_max_ps(m, *v);
    }
    let max = _mm512_reduce_max_ps(m);
    let mut e = [_mm512_setzero_ps(); NP];
    let mut inv = 0.0;
    if max != f32::NEG_INFINITY {
        let mut sum = _mm512_setzero_ps();
        for p in 0..NP {
            e[p] = exp16(_mm512_sub_ps(x[p], _mm512_set1_ps(max)));
            sum = _mm512_add_ps(sum, e[p]);
        }
        inv = 1.0 / sum16(sum);
    }
    for p in 0..NP {
        // SAFETY: the lanes of `inside[p]` are columns < n of row i, inside `out`.
        unsafe { _mm512_mask_storeu_ps(out.as_mut_ptr().add(i * n + p * WIDTH), inside[p], e[p]) };
    }
    stats[2 * i] = max;
    stats[2 * i + 1] = inv;
}

/// Backward, fused: `out` = the probabilities `e^(S − m)/Σ` recomputed from `Q`, the `Kᵀ`
/// panels, the same terms and the forward's `stats` (`(m, 1/Σ)` per row): the same scores,
/// bit for bit, as [`scores_softmax`] saw; excluded keys and fully excluded rows zero.
///
/// # Panics
/// If a slice is too short for the shapes.
#[target_feature(enable = "avx512f")]
pub fn scores_probabilities(
    (a, rows, stride): (&[f32], usize, usize),
    (panels, n): (&[f32], usize),
    terms: &ScoreTerms<'_>,
    stats: &[f32],
    out: &mut [f32],
) {
    check_fused(a, rows, stride, panels, n, terms);
    assert!(out.len() >= rows * n && stats.len() >= 2 * rows);
    match n.div_ceil(WIDTH) {
        1 => probability_panels::<1>((a, rows, stride), panels, n, terms, stats, out),
        2 => probability_panels::<2>((a, rows, stride), panels, n, terms, stats, out),
        3 => probability_panels::<3>((a, rows, stride), panels, n, terms, stats, out),
        _ => probability_panels::<4>((a, rows, stride), panels, n, terms, stats, out),
    }
}

/// [`scores_probabilities`] with `NP` panels.
#[target_feature(enable = "avx512f")]
fn probability_panels<const NP: usize>(
    a: (&[f32], usize, usize),
    panels: &[f32],
    n: usize,
    terms: &ScoreTerms<'_>,
    stats: &[f32],
    out: &mut [f32],
) {
    each_score_row::<NP>(a, panels, |acc, i| {
        probability_row::<NP>(acc, i, n, terms, stats, out)
    });
}

/// One row of [`scores_probabilities`] from its accumulators.
///
/// # Panics
/// As [`score_row`], or if `out` has no row `i` (checked here).
#[inline]
#[target_feature(enable = "avx512f")]
fn probability_row<const NP: usize>(
    acc: &[__m512; NP],
    i: usize,
    n: usize,
    terms: &ScoreTerms<'_>,
    stats: &[f32],
    out: &mut [f32],
) {
    let (x, inside) = score_row::<NP>(acc, i, n, terms);
    assert!(
        out.len() >= (i + 1) * n,
        "probability_row: no row {i} in the output"
    );
    let (max, inv) = (stats[2 * i], stats[2 * i + 1]);
    for p in 0..NP {
        let e = if max == f32::NEG_INFINITY {
            _mm512_setzero_ps()
        } else {
            let e = exp16(_mm512_sub_ps(x[p], _mm512_set1_ps(max)));
            _mm512_mul_ps(e, _mm512_set1_ps(inv))
        };
        // SAFETY: the lanes of `inside[p]` are columns < n of row i, inside `out`.
        unsafe { _mm512_mask_storeu_ps(out.as_mut_ptr().add(i * n + p * WIDTH), inside[p], e) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::attention::avx512::testing::{close, values};
    use crate::attention::avx512::{available, transpose_panels};

    #[test]
    fn exp16_gives_the_scalar_exp_bits() {
        if !available() {
            eprintln!("skipped: no AVX-512F on this CPU");
            return;
        }
        let mut xs: Vec<f32> = (0..4001).map(|i| -100.0 + i as f32 * 0.047).collect();
        xs.extend([
            f32::NEG_INFINITY,
            f32::INFINITY,
            f32::NAN,
            -0.0,
            88.0,
            -87.0,
        ]);
        xs.resize(xs.len().div_ceil(16) * 16, 0.0);
        let mut want = xs.clone();
        <f32 as autograd::Float>::exp_slice(&mut want);
        for (c, w) in xs.chunks_exact(16).zip(want.chunks_exact(16)) {
            let mut got = [0.0f32; 16];
            unsafe { _mm512_storeu_ps(got.as_mut_ptr(), exp16(_mm512_loadu_ps(c.as_ptr()))) };
            for l in 0..16 {
                assert!(
                    got[l].to_bits() == w[l].to_bits() || (got[l].is_nan() && w[l].is_nan()),
                    "e^{}: {} vs {}",
                    c[l],
                    got[l],
                    w[l]
                );
            }
        }
    }

    #[test]
    fn fused_scores_softmax_and_probabilities_match_the_definition() {
        if !available() {
            eprintln!("skipped: no AVX-512F on this CPU");
            return;
        }
        for (rows, n, excluded, with_bias) in [
            (3, 8, 0u64, false),
            (5, 12, 0b101, true),
            (9, 64, 1 << 63 | 1, true),
            (2, 40, u64::MAX, true),
            (6, 33, 0, false),
        ] {
            let stride = 32;
            let (q, k) = (values(rows * stride, 8), values(n * stride, 9));
            let bias: Vec<f32> = values(rows * n, 10).iter().map(|x| 2.0 * x).collect();
            let mut panels = vec![0.0; n.div_ceil(WIDTH) * 256];
            unsafe { transpose_panels(&k, n, stride, &mut panels) };
            let terms = ScoreTerms {
                alpha: 0.25,
                bias: with_bias.then_some(&bias[..]),
                excluded,
            };
            let (mut num, mut stats) = (vec![0.0; rows * n], vec![0.0; 2 * rows]);
            unsafe {
                scores_softmax(
                    (&q, rows, stride),
                    (&panels, n),
                    &terms,
                    &mut num,
                    &mut stats,
                )
            };
            let mut p = vec![0.0; rows * n];
            unsafe {
                scores_probabilities((&q, rows, stride), (&panels, n), &terms, &stats, &mut p)
            };
            for i in 0..rows {
                let score = |j: usize| {
                    let dot: f64 = (0..WIDTH)
                        .map(|c| q[i * stride + c] as f64 * k[j * stride + c] as f64)
                        .sum();
                    0.25 * dot
                        + if with_bias {
                            bias[i * n + j] as f64
                        } else {
                            0.0
                        }
                };
                let kept: Vec<usize> = (0..n).filter(|j| excluded >> j & 1 == 0).collect();
                let max = kept
                    .iter()
                    .map(|&j| score(j))
                    .fold(f64::NEG_INFINITY, f64::max);
                let total: f64 = kept.iter().map(|&j| (score(j) - max).exp()).sum();
                for j in 0..n {
                    let e = if kept.contains(&j) {
                        (score(j) - max).exp()
                    } else {
                        0.0
                    };
                    assert!(close(num[i * n + j], e), "numerator {rows}×{n} ({i}, {j})");
                    let prob = if kept.is_empty() { 0.0 } else { e / total };
                    assert!(
                        close(p[i * n + j], prob),
                        "probability {rows}×{n} ({i}, {j})"
                    );
                }
                if kept.is_empty() {
                    assert_eq!((stats[2 * i], stats[2 * i + 1]), (f32::NEG_INFINITY, 0.0));
                } else {
                    assert!(close(stats[2 * i], max) && close(stats[2 * i + 1], 1.0 / total));
                }
            }
        }
    }
}
