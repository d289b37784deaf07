//! The softmax over keys in the transposed layout: per query lane the maximum over the key
//! rows, the shift and exp in one pass, then the sums in the order of the generic row sum.

use std::arch::x86_64::*;

use super::{BLOCK, MAX_KEYS, load, store, vectors};

/// The bottom of the range of the engine's `f32` exp: below it the result is 0.
const EXP_LO: f32 = -87.336_55;
/// The top of that range: above it the result is `+inf`.
const EXP_HI: f32 = 88.722_83;

/// The engine's `f32` exp (`autograd`'s Cephes `exp_f32`) of lanes already clamped to
/// `[EXP_LO, EXP_HI]`, operation for operation: `n = round(x·log2 e)` by the shifter trick,
/// `r = x − n·ln 2` in two parts, the degree-5 polynomial, `2^n` from the exponent bits.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn exp8_in_range(c: __m256) -> __m256 {
    const SHIFTER: f32 = 12_582_912.0;
    let set = |x: f32| _mm256_set1_ps(x);
    let k = _mm256_fmadd_ps(c, set(std::f32::consts::LOG2_E), set(SHIFTER));
    let n = _mm256_sub_ps(k, set(SHIFTER));
    let r = _mm256_fmadd_ps(
        n,
        set(2.121_944_4e-4),
        _mm256_fmadd_ps(n, set(-0.693_359_4), c),
    );
    let r2 = _mm256_mul_ps(r, r);
    let mut p = set(1.987_569_1e-4);
    for coef in [
        1.398_199_9e-3,
        8.333_452e-3,
        4.166_579_6e-2,
        1.666_666_5e-1,
        0.5,
    ] {
        p = _mm256_fmadd_ps(p, r, set(coef));
    }
    let e = _mm256_add_ps(_mm256_fmadd_ps(p, r2, r), set(1.0));
    let bits = _mm256_sub_epi32(_mm256_castps_si256(k), _mm256_set1_epi32(0x4B40_0000));
    let bits = _mm256_slli_epi32::<23>(_mm256_add_epi32(bits, _mm256_set1_epi32(127)));
    _mm256_mul_ps(e, _mm256_castsi256_ps(bits))
}

/// The engine's `f32` exp on eight lanes, so it gives the same bits: the clamp, then
/// [`exp8_in_range`], then 0 below the range, `+inf` above it, NaN kept.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn exp8(v: __m256) -> __m256 {
    let set = |x: f32| _mm256_set1_ps(x);
    // `f32::clamp(v, LO, HI)`: max then min (NaN handled at the end).
    let y = exp8_in_range(_mm256_min_ps(_mm256_max_ps(v, set(EXP_LO)), set(EXP_HI)));
    let y = _mm256_blendv_ps(y, set(0.0), _mm256_cmp_ps::<_CMP_LT_OQ>(v, set(EXP_LO)));
    let y = _mm256_blendv_ps(
        y,
        set(f32::INFINITY),
        _mm256_cmp_ps::<_CMP_GT_OQ>(v, set(EXP_HI)),
    );
    _mm256_blendv_ps(y, v, _mm256_cmp_ps::<_CMP_UNORD_Q>(v, v))
}

/// [`exp8`] for lanes that are at most 0 or `-inf`, never NaN (a score shifted by a finite
/// maximum at least as large): the same bits with the steps that cannot apply there left
/// out — the clamp at the top, `+inf` above the range, NaN kept — so about a fifth fewer
/// operations, and fewer registers live across [`shift_t`]'s loop.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn exp8_nonpositive(v: __m256) -> __m256 {
    let low = _mm256_set1_ps(EXP_LO);
    // `exp8`'s clamp: `max(v, LO)`, then `min(·, HI)`, which leaves a value ≤ 0 unchanged.
    let y = exp8_in_range(_mm256_max_ps(v, low));
    // `exp8`'s 0 below the range (`+0.0`, as its blend gives).
    _mm256_andnot_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(v, low), y)
}

/// Checks a transposed block of `nk` key rows.
#[track_caller]
fn check(op: &str, st: &[f32], nk: usize, nq: usize) {
    assert!(
        nk <= MAX_KEYS && (1..=BLOCK).contains(&nq) && st.len() >= nk * BLOCK,
        "{op}: {} elements for {nk} keys × {nq} queries",
        st.len()
    );
}

/// Per query lane `l < nq` of the transposed scores `st` (`nk` rows of [`BLOCK`] lanes): the
/// maximum over the keys into `max[l]` (with `find_max`; else `max` holds the forward's,
/// as backward recomputes the probabilities), then every score replaced by `e^(s − max)`
/// (by 0 where the maximum is `-inf`: every key excluded). Lanes from `nq` to the next
/// multiple of eight are computed too and hold nothing of use.
///
/// A vector of lanes whose maximum is finite, with no NaN score and none above that maximum
/// (always so in forward, and in backward unless the scores changed) takes
/// [`exp8_nonpositive`]: every shifted score is then at most 0 or `-inf`, where it gives
/// [`exp8`]'s bits. Any other vector takes `exp8` itself.
///
/// # Panics
/// If `nk` is above [`MAX_KEYS`], `nq` is 0 or above 16, or `st` is too short.
#[target_feature(enable = "avx2,fma")]
pub fn shift_t(st: &mut [f32], nk: usize, nq: usize, max: &mut [f32; BLOCK], find_max: bool) {
    check("shift_t", st, nk, nq);
    let neg_inf = _mm256_set1_ps(f32::NEG_INFINITY);
    for v in 0..vectors(nq) {
        // The lanes' maximum over the keys (in the order the generic code takes it) and
        // whether any score is NaN.
        let (mut seen, mut nan) = (neg_inf, _mm256_setzero_ps());
        for j in 0..nk {
            // SAFETY: row j < nk of `st` is inside it (checked above).
            let x = unsafe { load(st, j * BLOCK + v * 8) };
            seen = _mm256_max_ps(seen, x);
            nan = _mm256_or_ps(nan, _mm256_cmp_ps::<_CMP_UNORD_Q>(x, x));
        }
        let m = if find_max {
            // SAFETY: lanes v·8..v·8 + 8 ≤ 16 of `max`.
            unsafe { store(max, v * 8, seen) };
            seen
        } else {
            // SAFETY: as above.
            unsafe { load(max, v * 8) }
        };
        let finite = _mm256_cmp_ps::<_CMP_LT_OQ>(
            _mm256_andnot_ps(_mm256_set1_ps(-0.0), m),
            _mm256_set1_ps(f32::INFINITY),
        );
        let bounded = _mm256_cmp_ps::<_CMP_LE_OQ>(seen, m);
        let fast = _mm256_andnot_ps(nan, _mm256_and_ps(finite, bounded));
        if _mm256_movemask_ps(fast) == 0xff {
            for j in 0..nk {
                let at = j * BLOCK + v * 8;
                // SAFETY: row j < nk of `st` is inside it (checked above).
                let x = unsafe { load(st, at) };
                // SAFETY: as above.
                unsafe { store(st, at, exp8_nonpositive(_mm256_sub_ps(x, m))) };
            }
            continue;
        }
        let none = _mm256_cmp_ps::<_CMP_EQ_OQ>(m, neg_inf);
        for j in 0..nk {
            let at = j * BLOCK + v * 8;
            // SAFETY: row j < nk of `st` is inside it (checked above).
            let x = unsafe { load(st, at) };
            let x = _mm256_blendv_ps(_mm256_sub_ps(x, m), neg_inf, none);
            // SAFETY: as above.
            unsafe { store(st, at, exp8(x)) };
        }
    }
}

/// Per query lane `l < nq`: `inv[l] = 1 / Σ_j st[j·16 + l]` (0 where `max[l]` is `-inf`),
/// the sum in the generic code's order: for short rows (`long` false) that of
/// `autograd::kernels::reduce::sum_slice` — eight accumulators over the first `8·⌊nk/8⌋`
/// keys, combined pairwise, then the rest added in turn; for long rows that of the engine's
/// `exp_shift_sum` — sixteen accumulators over the keys, then halved (`l + 8`, `l + 4`,
/// `l + 2`, `l + 1`).
///
/// # Panics
/// As [`shift_t`].
#[target_feature(enable = "avx2,fma")]
pub fn sums_t(
    st: &[f32],
    nk: usize,
    nq: usize,
    long: bool,
    max: &[f32; BLOCK],
    inv: &mut [f32; BLOCK],
) {
    check("sums_t", st, nk, nq);
    for v in 0..vectors(nq) {
        // SAFETY (every load below): row j < nk of `st` is inside it (checked above), lanes
        // v·8..v·8 + 8 of `max` and `inv` are inside them.
        let row = |j: usize| unsafe { load(st, j * BLOCK + v * 8) };
        let sum = if long {
            let mut acc = [_mm256_setzero_ps(); 16];
            for j in 0..nk {
                acc[j % 16] = _mm256_add_ps(acc[j % 16], row(j));
            }
            let mut width = 8;
            while width > 0 {
                for l in 0..width {
                    acc[l] = _mm256_add_ps(acc[l], acc[l + width]);
                }
                width /= 2;
            }
            acc[0]
        } else {
            let full = nk / 8 * 8;
            let mut acc = [_mm256_setzero_ps(); 8];
            for j in 0..full {
                acc[j % 8] = _mm256_add_ps(acc[j % 8], row(j));
            }
            let mut tail = _mm256_set1_ps(-0.0);
            for j in full..nk {
                tail = _mm256_add_ps(tail, row(j));
            }
            let pair = |a: usize, b: usize| _mm256_add_ps(acc[a], acc[b]);
            _mm256_add_ps(
                _mm256_add_ps(
                    _mm256_add_ps(pair(0, 4), pair(1, 5)),
                    _mm256_add_ps(pair(2, 6), pair(3, 7)),
                ),
                tail,
            )
        };
        let m = unsafe { load(max, v * 8) };
        let none = _mm256_cmp_ps::<_CMP_EQ_OQ>(m, _mm256_set1_ps(f32::NEG_INFINITY));
        let r = _mm256_div_ps(_mm256_set1_ps(1.0), sum);
        unsafe { store(inv, v * 8, _mm256_blendv_ps(r, _mm256_setzero_ps(), none)) };
    }
}

/// `st[j·16 + l] *= inv[l]` for keys `j < nk` and the lanes of `nq` queries: the numerators
/// made probabilities.
///
/// # Panics
/// As [`shift_t`].
#[target_feature(enable = "avx2,fma")]
pub fn scale_t(st: &mut [f32], nk: usize, nq: usize, inv: &[f32; BLOCK]) {
    check("scale_t", st, nk, nq);
    for v in 0..vectors(nq) {
        // SAFETY: lanes v·8..v·8 + 8 of `inv`; row j < nk of `st` (checked above).
        let s = unsafe { load(inv, v * 8) };
        for j in 0..nk {
            let at = j * BLOCK + v * 8;
            unsafe { store(st, at, _mm256_mul_ps(load(st, at), s)) };
        }
    }
}

/// `dp[j·16 + l] = p[j·16 + l] · (dp[j·16 + l] − d[l])` for keys `j < nk` and the lanes of
/// `nq` queries: `dS = P ⊙ (dP − rowsum(dO ⊙ O))`, as the generic backward computes it.
///
/// # Panics
/// As [`shift_t`], or if `p` is shorter than `dp` needs.
#[target_feature(enable = "avx2,fma")]
pub fn grad_scores_t(p: &[f32], dp: &mut [f32], nk: usize, nq: usize, d: &[f32; BLOCK]) {
    check("grad_scores_t", dp, nk, nq);
    check("grad_scores_t", p, nk, nq);
    for v in 0..vectors(nq) {
        // SAFETY: lanes v·8..v·8 + 8 of `d`; row j < nk of `p` and `dp` (checked above).
        let dv = unsafe { load(d, v * 8) };
        for j in 0..nk {
            let at = j * BLOCK + v * 8;
            unsafe {
                let x = _mm256_mul_ps(load(p, at), _mm256_sub_ps(load(dp, at), dv));
                store(dp, at, x);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::available;
    use super::*;

    #[test]
    fn exp8_nonpositive_gives_exp8_bits_at_and_below_zero() {
        if !available() {
            eprintln!("skipped: no AVX2 and FMA on this CPU");
            return;
        }
        let mut xs: Vec<f32> = (0..4000).map(|i| -i as f32 * 0.031).collect();
        xs.extend([
            f32::NEG_INFINITY,
            -0.0,
            0.0,
            EXP_LO,
            -87.4,
            -1e-30,
            f32::MIN,
        ]);
        xs.resize(xs.len().div_ceil(8) * 8, -3.0);
        for c in xs.chunks_exact(8) {
            let (mut fast, mut full) = ([0.0f32; 8], [0.0f32; 8]);
            // SAFETY: the CPU has AVX2 and FMA (checked above); eight lanes each way.
            unsafe {
                let v = _mm256_loadu_ps(c.as_ptr());
                _mm256_storeu_ps(fast.as_mut_ptr(), exp8_nonpositive(v));
                _mm256_storeu_ps(full.as_mut_ptr(), exp8(v));
            }
            for ((f, g), x) in fast.iter().zip(&full).zip(c) {
                assert_eq!(f.to_bits(), g.to_bits(), "exp({x}): {f} against {g}");
            }
        }
    }

    /// `shift_t` as it was before its fast path: `exp8` on every shifted score.
    fn shift_reference(st: &mut [f32], nk: usize, max: &[f32; BLOCK]) {
        for j in 0..nk {
            for l in 0..BLOCK {
                let x = &mut st[j * BLOCK + l];
                let shifted = if max[l] == f32::NEG_INFINITY {
                    f32::NEG_INFINITY
                } else {
                    *x - max[l]
                };
                let mut lanes = [shifted; 8];
                // SAFETY: the caller checked for AVX2 and FMA; eight lanes each way.
                unsafe {
                    _mm256_storeu_ps(lanes.as_mut_ptr(), exp8(_mm256_loadu_ps(lanes.as_ptr())))
                };
                *x = lanes[0];
            }
        }
    }

    #[test]
    fn shift_t_gives_the_bits_of_exp8_on_every_kind_of_block() {
        if !available() {
            eprintln!("skipped: no AVX2 and FMA on this CPU");
            return;
        }
        let nk = 12;
        let base: Vec<f32> = (0..nk * BLOCK)
            .map(|e| ((e * 7919) % 211) as f32 / 9.0 - 11.0)
            .collect();
        // (what to change in the block, whether backward's saved maximum is used).
        type Edit = fn(&mut [f32], &mut [f32; BLOCK]);
        let cases: [(&str, Edit, bool); 6] = [
            ("plain forward", |_, _| {}, true),
            (
                "excluded keys",
                |st, _| st[3 * BLOCK + 2] = f32::NEG_INFINITY,
                true,
            ),
            (
                "every key excluded in one lane",
                |st, _| (0..12).for_each(|j| st[j * BLOCK + 9] = f32::NEG_INFINITY),
                true,
            ),
            ("a NaN score", |st, _| st[5 * BLOCK + 1] = f32::NAN, true),
            ("backward, the saved maximum", |_, _| {}, false),
            (
                "backward, a score above the saved maximum",
                |st, max| st[4 * BLOCK + 3] = max[3] + 100.0,
                false,
            ),
        ];
        for (name, edit, find_max) in cases {
            let mut st = base.clone();
            let mut max = [0.0f32; BLOCK];
            for l in 0..BLOCK {
                max[l] = (0..nk)
                    .map(|j| st[j * BLOCK + l])
                    .fold(f32::NEG_INFINITY, f32::max);
            }
            edit(&mut st, &mut max);
            let mut want = st.clone();
            let mut got_max = max;
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            unsafe { shift_t(&mut st, nk, BLOCK, &mut got_max, find_max) };
            if find_max {
                // The maximum's own order (NaN skipped as `_mm256_max_ps` skips it) is the
                // pair tests' business; the exps must follow whatever it found.
                max = got_max;
            }
            shift_reference(&mut want, nk, &max);
            for (e, (g, w)) in st.iter().zip(&want).enumerate() {
                assert!(
                    g.to_bits() == w.to_bits() || (g.is_nan() && w.is_nan()),
                    "{name}: element {e}: {g} against {w}"
                );
            }
        }
    }

    #[test]
    fn exp8_gives_the_scalar_exp_bits() {
        if !available() {
            eprintln!("skipped: no AVX2 and FMA on this CPU");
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
        xs.resize(xs.len().div_ceil(8) * 8, 0.0);
        let mut want = xs.clone();
        <f32 as autograd::Float>::exp_slice(&mut want);
        for (c, w) in xs.chunks_exact(8).zip(want.chunks_exact(8)) {
            let mut got = [0.0f32; 8];
            // SAFETY: the CPU has AVX2 and FMA (checked above); eight lanes each way.
            unsafe { _mm256_storeu_ps(got.as_mut_ptr(), exp8(_mm256_loadu_ps(c.as_ptr()))) };
            for (g, w) in got.iter().zip(w) {
                assert!(
                    g.to_bits() == w.to_bits() || (g.is_nan() && w.is_nan()),
                    "{g} against {w}"
                );
            }
        }
    }
}
