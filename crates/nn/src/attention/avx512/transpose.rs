//! `K` (or `V`) rows into `[16, 16]` panels of `Kᵀ` with an in-register transpose.

use std::arch::x86_64::*;

use super::{MAX_KEYS, WIDTH};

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::attention::avx512::available;
    use crate::attention::avx512::testing::values;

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
}
