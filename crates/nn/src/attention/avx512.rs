//! AVX-512 kernels for the small path in f32 at the model's head width (`d_head = 16`, one
//! 512-bit vector per row of `Q`, `K`, `V`, `O`): the register blocking that
//! [`super::small`] asks the compiler for, written with explicit intrinsics so the code
//! generation does not depend on the auto-vectoriser (which, for the 64-key blocks of
//! spatial attention, spilled row pointers and unpacked vector loads lane by lane).
//!
//! - [`transpose_panels`]: `K` (or `V`) rows into `[16, 16]` panels of `Kᵀ`, sixteen keys per
//!   panel, with an in-register 16 × 16 transpose (64 shuffles instead of 256 scalar stores);
//! - [`a_bt`]: `S = α A Bᵀ` from those panels, four rows × up to four panels of
//!   accumulators (up to 64 keys in registers);
//! - [`c_b`] / [`ct_b`]: `O = α C B` and `O = α Cᵀ B`, eight output rows at a time (eight
//!   independent fused multiply-add chains), each coefficient one broadcast;
//! - [`scores_softmax`] / [`scores_probabilities`]: `QKᵀ` with the softmax in its epilogue —
//!   scale, bias, mask, row maximum, exp and row sum while a row's (up to four) score
//!   vectors are still in registers (the generic code makes four passes over the block), with
//!   an exp that performs the same operations in the same order as autograd's scalar `f32`
//!   exp, so it gives the same bits.
//!
//! Every output element is a sum in a fixed order (over the inner index, ascending), so
//! results do not depend on the thread count. The caller checks [`available`] first.

use std::arch::x86_64::*;

/// The head width these kernels are written for: one vector.
pub const WIDTH: usize = 16;

/// The most keys [`a_bt`] takes (four panels).
pub const MAX_KEYS: usize = 4 * WIDTH;

/// Whether this CPU has AVX-512F (std caches the CPUID answer; this is an atomic load).
#[inline]
pub fn available() -> bool {
    is_x86_feature_detected!("avx512f")
}

/// Mask of the first `w` lanes.
#[inline(always)]
fn lanes(w: usize) -> __mmask16 {
    if w >= WIDTH {
        0xFFFF
    } else {
        ((1u32 << w) - 1) as __mmask16
    }
}

/// Writes `rows` rows of 16 (`src`, row `r` at `src[r·stride..]`, `rows ≤ 64`) transposed into
/// `dst` as panels: panel `p` (`dst[p·256..]`, `[16, 16]`) holds keys `16p..16p+16` as its
/// columns, `dst[p·256 + c·16 + r] = src[(16p + r)·stride + c]`; lanes past `rows` are zero.
///
/// # Panics
/// If `src` or `dst` is too short.
#[target_feature(enable = "avx512f")]
pub fn transpose_panels(src: &[f32], rows: usize, stride: usize, dst: &mut [f32]) {
    assert!(
        rows <= MAX_KEYS,
        "transpose_panels: {rows} rows > {MAX_KEYS}"
    );
    assert!(rows == 0 || src.len() >= (rows - 1) * stride + WIDTH);
    assert!(dst.len() >= rows.div_ceil(WIDTH) * WIDTH * WIDTH);
    for (p, r0) in (0..rows).step_by(WIDTH).enumerate() {
        let n = WIDTH.min(rows - r0);
        // SAFETY: rows r0..r0+n of 16 lie inside `src` (checked above).
        let row = |r: usize| {
            if r < n {
                unsafe { _mm512_loadu_ps(src.as_ptr().add((r0 + r) * stride)) }
            } else {
                _mm512_setzero_ps()
            }
        };
        let t = transpose16(std::array::from_fn(row));
        for (c, v) in t.iter().enumerate() {
            // SAFETY: panel p has 256 elements inside `dst` (checked above).
            unsafe { _mm512_storeu_ps(dst.as_mut_ptr().add(p * WIDTH * WIDTH + c * WIDTH), *v) };
        }
    }
}

/// The 16 × 16 transpose of sixteen row vectors: element `c` of row `r` becomes element
/// `r` of row `c` (unpack pairs, then pairs of pairs, then 128-bit lanes twice).
#[target_feature(enable = "avx512f")]
fn transpose16(r: [__m512; 16]) -> [__m512; 16] {
    let lo = |a, b| _mm512_unpacklo_ps(a, b);
    let hi = |a, b| _mm512_unpackhi_ps(a, b);
    let t: [__m512; 16] = std::array::from_fn(|k| {
        let (a, b) = (r[2 * (k / 2)], r[2 * (k / 2) + 1]);
        if k % 2 == 0 { lo(a, b) } else { hi(a, b) }
    });
    // Row quads: u[4g + m] holds, per 128-bit lane L, column 4L + m of rows 4g..4g+4.
    let pd = |x: __m512| _mm512_castps_pd(x);
    let u: [__m512; 16] = std::array::from_fn(|k| {
        let (g, m) = (k / 4, k % 4);
        let (a, b) = (t[4 * g + (m / 2)], t[4 * g + 2 + (m / 2)]);
        if m % 2 == 0 {
            _mm512_castpd_ps(_mm512_unpacklo_pd(pd(a), pd(b)))
        } else {
            _mm512_castpd_ps(_mm512_unpackhi_pd(pd(a), pd(b)))
        }
    });
    // Pairs of quads: v[m] (and v[4 + m]) join rows 0..8's lanes 0, 2 (1, 3); v[8 + ..] rows
    // 8..16's.
    let v: [__m512; 16] = std::array::from_fn(|k| {
        let (half, odd, m) = (k / 8, (k / 4) % 2, k % 4);
        let (a, b) = (u[8 * half + m], u[8 * half + 4 + m]);
        if odd == 0 {
            _mm512_shuffle_f32x4::<0x88>(a, b)
        } else {
            _mm512_shuffle_f32x4::<0xDD>(a, b)
        }
    });
    // Columns k and k + 8 from v[k] (rows 0..8) and v[8 + k] (rows 8..16).
    std::array::from_fn(|c| {
        let (k, second) = (c % 8, c / 8);
        if second == 0 {
            _mm512_shuffle_f32x4::<0x88>(v[k], v[8 + k])
        } else {
            _mm512_shuffle_f32x4::<0xDD>(v[k], v[8 + k])
        }
    })
}

/// `out[i·n + j] = alpha · Σ_c a[i·stride + c] · b[j][c]` for `i < rows`, `j < n ≤ 64`,
/// `c < 16`, with `b` given as [`transpose_panels`]' panels.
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

/// Rows `i..i + R` of [`a_bt`] with `NP` panels (the caller checked every bound).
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
/// in registers (the caller checked every bound).
#[inline]
#[target_feature(enable = "avx512f")]
fn dot_block<const R: usize, const NP: usize>(
    a: &[f32],
    i: usize,
    stride: usize,
    panels: &[f32],
) -> [[__m512; NP]; R] {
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

/// Output rows `i..i + R` of [`coef_b`] (the caller checked every bound).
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
#[inline]
#[target_feature(enable = "avx512f")]
fn score_row<const NP: usize>(
    acc: &[__m512; NP],
    i: usize,
    n: usize,
    terms: &ScoreTerms<'_>,
) -> ([__m512; NP], [__mmask16; NP]) {
    let alpha = _mm512_set1_ps(terms.alpha);
    let mut x = [_mm512_setzero_ps(); NP];
    let mut inside = [0 as __mmask16; NP];
    for p in 0..NP {
        inside[p] = lanes(n - p * WIDTH);
        let keep = inside[p] & !((terms.excluded >> (p * WIDTH)) as __mmask16);
        let mut v = _mm512_mul_ps(alpha, acc[p]);
        if let Some(bias) = terms.bias {
            // SAFETY: the lanes of `inside[p]` are columns < n of row i (the caller checked).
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
/// given as [`transpose_panels`]' panels.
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

/// [`scores_softmax`] with `NP` panels, four rows at a time.
#[target_feature(enable = "avx512f")]
fn softmax_panels<const NP: usize>(
    (a, rows, stride): (&[f32], usize, usize),
    panels: &[f32],
    n: usize,
    terms: &ScoreTerms<'_>,
    out: &mut [f32],
    stats: &mut [f32],
) {
    let mut i = 0;
    while i < rows {
        if i + 4 <= rows {
            let acc = dot_block::<4, NP>(a, i, stride, panels);
            for (r, acc) in acc.iter().enumerate() {
                softmax_row::<NP>(acc, i + r, n, terms, out, stats);
            }
            i += 4;
        } else {
            let acc = dot_block::<1, NP>(a, i, stride, panels);
            softmax_row::<NP>(&acc[0], i, n, terms, out, stats);
            i += 1;
        }
    }
}

/// One row of [`scores_softmax`] from its accumulators.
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

/// [`scores_probabilities`] with `NP` panels, four rows at a time.
#[target_feature(enable = "avx512f")]
fn probability_panels<const NP: usize>(
    (a, rows, stride): (&[f32], usize, usize),
    panels: &[f32],
    n: usize,
    terms: &ScoreTerms<'_>,
    stats: &[f32],
    out: &mut [f32],
) {
    let mut i = 0;
    while i < rows {
        if i + 4 <= rows {
            let acc = dot_block::<4, NP>(a, i, stride, panels);
            for (r, acc) in acc.iter().enumerate() {
                probability_row::<NP>(acc, i + r, n, terms, stats, out);
            }
            i += 4;
        } else {
            let acc = dot_block::<1, NP>(a, i, stride, panels);
            probability_row::<NP>(&acc[0], i, n, terms, stats, out);
            i += 1;
        }
    }
}

/// One row of [`scores_probabilities`] from its accumulators.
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

    fn values(len: usize, seed: usize) -> Vec<f32> {
        (0..len)
            .map(|i| (((i + seed) * 7919) % 101) as f32 / 50.0 - 1.0)
            .collect()
    }

    fn close(got: f32, want: f64) -> bool {
        (got as f64 - want).abs() <= 1e-5 * (1.0 + want.abs())
    }

    #[test]
    fn transpose_panels_lays_rows_out_as_columns() {
        if !available() {
            eprintln!("skipped: no AVX-512F on this CPU");
            return;
        }
        for (rows, stride) in [(1, 16), (7, 16), (16, 48), (40, 128), (64, 16)] {
            let src = values(rows * stride, 1);
            let mut dst = vec![f32::NAN; rows.div_ceil(WIDTH) * 256];
            unsafe { transpose_panels(&src, rows, stride, &mut dst) };
            for r in 0..rows.div_ceil(WIDTH) * WIDTH {
                for c in 0..WIDTH {
                    let want = if r < rows { src[r * stride + c] } else { 0.0 };
                    let got = dst[(r / WIDTH) * 256 + c * WIDTH + r % WIDTH];
                    assert_eq!(got, want, "{rows} rows: ({r}, {c})");
                }
            }
        }
    }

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
