//! Query rows into lanes: `Qᵀ` (or `dOᵀ`) of up to sixteen rows, with 8 × 8 in-register
//! transposes (24 shuffles per 64 elements instead of 64 scalar stores).

use std::arch::x86_64::*;

use super::{BLOCK, WIDTH, load, store, vectors};

/// Rows `0..nq` (`nq ≤ 16`) of `src`, `stride` apart, each [`WIDTH`] wide, transposed:
/// `out[c·16 + l] = src[l·stride + c]`, lanes `l ≥ nq` zero (for `nq ≤ 8` only lanes
/// `0..8` are written; the caller reads no others).
///
/// # Panics
/// If `nq` is 0 or above 16, or `src` does not hold the rows.
#[target_feature(enable = "avx2,fma")]
pub fn transpose_queries(src: &[f32], nq: usize, stride: usize, out: &mut [f32; WIDTH * BLOCK]) {
    assert!(
        (1..=BLOCK).contains(&nq) && stride >= WIDTH && src.len() >= (nq - 1) * stride + WIDTH,
        "transpose_queries: {nq} rows at stride {stride} in {} elements",
        src.len()
    );
    for half in 0..vectors(nq) {
        let l0 = half * 8;
        for c0 in [0, 8] {
            // SAFETY: row l0 + l < nq starts at (l0 + l)·stride and has WIDTH elements, so
            // columns c0..c0 + 8 are inside `src` (checked above); absent rows read nothing.
            let rows: [__m256; 8] = std::array::from_fn(|l| {
                if l0 + l < nq {
                    unsafe { load(src, (l0 + l) * stride + c0) }
                } else {
                    _mm256_setzero_ps()
                }
            });
            let cols = transpose8(rows);
            for (c, v) in cols.into_iter().enumerate() {
                // SAFETY: (c0 + c)·16 + l0 + 8 ≤ 15·16 + 16 = 256 = out.len().
                unsafe { store(out, (c0 + c) * BLOCK + l0, v) };
            }
        }
    }
}

/// `st[j·16 + l] += src[bases[l] + j]` for query lanes `l < nq` (`nq ≤ 16`) and keys
/// `j < nk`: a `[nq, nk]` block of rows (a pair's bias, each query row anywhere in `src`)
/// added to transposed scores, eight keys × eight queries per 8 × 8 transpose.
///
/// # Panics
/// If `nq` is 0 or above 16, a row does not fit in `src`, or `st` is shorter than `nk` rows.
#[target_feature(enable = "avx2,fma")]
pub fn add_rows_t(src: &[f32], bases: &[usize; BLOCK], nq: usize, nk: usize, st: &mut [f32]) {
    assert!(
        (1..=BLOCK).contains(&nq)
            && bases[..nq].iter().all(|&b| b + nk <= src.len())
            && st.len() >= nk * BLOCK,
        "add_rows_t: {nq} rows of {nk} in {} elements, {} outputs",
        src.len(),
        st.len()
    );
    let full = nk / 8 * 8;
    for half in 0..vectors(nq) {
        let l0 = half * 8;
        for j0 in (0..full).step_by(8) {
            // SAFETY: row l0 + l < nq holds keys j0..j0 + 8 ≤ nk at bases[l0 + l] (checked).
            let rows: [__m256; 8] = std::array::from_fn(|l| {
                if l0 + l < nq {
                    unsafe { load(src, bases[l0 + l] + j0) }
                } else {
                    _mm256_setzero_ps()
                }
            });
            for (j, v) in transpose8(rows).into_iter().enumerate() {
                let at = (j0 + j) * BLOCK + l0;
                // SAFETY: key j0 + j < nk, so its row of `st` is inside it (checked).
                unsafe { store(st, at, _mm256_add_ps(load(st, at), v)) };
            }
        }
    }
    for l in 0..nq {
        for j in full..nk {
            st[j * BLOCK + l] += src[bases[l] + j];
        }
    }
}

/// `dst[l·nk + j] = st[j·16 + l]` for query lanes `l < nq` (`nq ≤ 16`) and keys `j < nk`:
/// transposed scores (a pair's `dSᵀ`) written back as `[nq, nk]` rows, eight keys × eight
/// queries per 8 × 8 transpose.
///
/// # Panics
/// If `nq` is 0 or above 16 or a slice is too short.
#[target_feature(enable = "avx2,fma")]
pub fn store_rows(st: &[f32], nq: usize, nk: usize, dst: &mut [f32]) {
    assert!(
        (1..=BLOCK).contains(&nq) && st.len() >= nk * BLOCK && dst.len() >= nq * nk,
        "store_rows: {nq} rows of {nk}, {} inputs, {} outputs",
        st.len(),
        dst.len()
    );
    let full = nk / 8 * 8;
    for half in 0..vectors(nq) {
        let l0 = half * 8;
        for j0 in (0..full).step_by(8) {
            // SAFETY: keys j0 + j < nk are rows of `st` (checked), lanes l0..l0 + 8 ≤ 16.
            let keys: [__m256; 8] =
                std::array::from_fn(|j| unsafe { load(st, (j0 + j) * BLOCK + l0) });
            for (l, v) in transpose8(keys).into_iter().enumerate().take(nq - l0) {
                // SAFETY: query l0 + l < nq, keys j0..j0 + 8 ≤ nk: inside `dst` (checked).
                unsafe { store(dst, (l0 + l) * nk + j0, v) };
            }
        }
    }
    for l in 0..nq {
        for j in full..nk {
            dst[l * nk + j] = st[j * BLOCK + l];
        }
    }
}

/// The 8 × 8 transpose: `out[c]` lane `l` = `rows[l]` lane `c`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn transpose8(r: [__m256; 8]) -> [__m256; 8] {
    let t0 = _mm256_unpacklo_ps(r[0], r[1]);
    let t1 = _mm256_unpackhi_ps(r[0], r[1]);
    let t2 = _mm256_unpacklo_ps(r[2], r[3]);
    let t3 = _mm256_unpackhi_ps(r[2], r[3]);
    let t4 = _mm256_unpacklo_ps(r[4], r[5]);
    let t5 = _mm256_unpackhi_ps(r[4], r[5]);
    let t6 = _mm256_unpacklo_ps(r[6], r[7]);
    let t7 = _mm256_unpackhi_ps(r[6], r[7]);
    let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
    let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
    let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
    let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
    let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
    let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
    let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
    let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
    [
        _mm256_permute2f128_ps::<0x20>(u0, u4),
        _mm256_permute2f128_ps::<0x20>(u1, u5),
        _mm256_permute2f128_ps::<0x20>(u2, u6),
        _mm256_permute2f128_ps::<0x20>(u3, u7),
        _mm256_permute2f128_ps::<0x31>(u0, u4),
        _mm256_permute2f128_ps::<0x31>(u1, u5),
        _mm256_permute2f128_ps::<0x31>(u2, u6),
        _mm256_permute2f128_ps::<0x31>(u3, u7),
    ]
}

#[cfg(test)]
mod tests {
    use super::super::{available, testing::values};
    use super::*;

    #[test]
    fn blocks_of_rows_go_in_and_out_of_lanes() {
        if !available() {
            eprintln!("skipped: no AVX2 and FMA on this CPU");
            return;
        }
        for (nq, nk) in [(1, 1), (5, 8), (8, 13), (12, 64), (16, 20), (9, 3)] {
            let src = values(40 * nq + nk, nk);
            let bases: [usize; BLOCK] = std::array::from_fn(|l| 40 * l.min(nq - 1) + l % 3);
            let st0 = values(nk * BLOCK, 2);
            let mut st = st0.clone();
            let mut back = vec![f32::NAN; nq * nk];
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            unsafe {
                add_rows_t(&src, &bases, nq, nk, &mut st);
                store_rows(&st, nq, nk, &mut back);
            }
            for l in 0..nq {
                for j in 0..nk {
                    let want = st0[j * BLOCK + l] + src[bases[l] + j];
                    assert_eq!(
                        st[j * BLOCK + l].to_bits(),
                        want.to_bits(),
                        "{nq}×{nk} ({l}, {j})"
                    );
                    assert_eq!(
                        back[l * nk + j].to_bits(),
                        want.to_bits(),
                        "{nq}×{nk} ({l}, {j})"
                    );
                }
            }
        }
    }

    #[test]
    fn rows_become_lanes() {
        if !available() {
            eprintln!("skipped: no AVX2 and FMA on this CPU");
            return;
        }
        for (nq, stride) in [(1, 16), (5, 16), (8, 64), (9, 40), (12, 128), (16, 16)] {
            let src = values((nq - 1) * stride + WIDTH, nq);
            let mut out = [f32::NAN; WIDTH * BLOCK];
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            unsafe { transpose_queries(&src, nq, stride, &mut out) };
            let lanes = if nq <= 8 { 8 } else { 16 };
            for c in 0..WIDTH {
                for l in 0..lanes {
                    let want = if l < nq { src[l * stride + c] } else { 0.0 };
                    assert_eq!(
                        out[c * BLOCK + l].to_bits(),
                        want.to_bits(),
                        "{nq} rows: ({c}, {l})"
                    );
                }
            }
        }
    }
}
