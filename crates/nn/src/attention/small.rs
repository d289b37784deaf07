//! Products of small attention blocks (at most [`LANES`] keys), written for the compiler to
//! keep in vector registers: a pair's `[Lq, Lk]` score block for 8–16 keys is far too small
//! for a general GEMM (faer's small-matrix path spends most of its time packing), so the
//! fused kernel computes these blocks here instead.
//!
//! Two shapes of product cover forward and backward:
//! - [`a_bt`]: `out[i, j] = α Σ_c a[i, c]·b[j, c]` with `b` given transposed and padded to
//!   [`LANES`] columns (`bt[c, j]`), so one output row is one vector accumulated over `c`;
//! - [`c_b`]: `out[i, :] = α Σ_j coef[i, j]·b[j, :]` with `b`'s rows padded to a multiple of
//!   [`LANES`], so each output row is a few vectors accumulated over `j`.
//!
//! Both process four rows at a time (four independent accumulator chains) and sum in a fixed
//! order, so results do not depend on the thread count.

use autograd::Float;

use super::rows::Rows;

/// Vector width of the small path: key blocks up to this many keys take it.
pub const LANES: usize = 16;

/// `width` rounded up to a multiple of [`LANES`].
pub fn padded(width: usize) -> usize {
    width.div_ceil(LANES) * LANES
}

/// Writes `src` (`rows ≤ LANES`) transposed into `dst` (`cols × LANES`):
/// `dst[c·LANES + r] = src[r][c]`. Lanes `r ≥ rows` are left as they are: the caller keeps
/// them zero (a scratch used for one shape is zeroed once).
pub fn transpose_padded<T: Float>(src: Rows<'_, T>, dst: &mut [T]) {
    let (rows, cols) = (src.rows, src.cols);
    assert!(rows <= LANES && dst.len() >= cols * LANES);
    if cols == LANES {
        // The model's head width: constant store offsets, no per-element bounds checks.
        let dst: &mut [T; LANES * LANES] = (&mut dst[..LANES * LANES])
            .try_into()
            .expect("LANES² block");
        let (raw, stride) = (src.raw(), src.stride);
        for (c, out) in dst.chunks_exact_mut(LANES).enumerate() {
            for (r, o) in out.iter_mut().take(rows).enumerate() {
                *o = raw[r * stride + c];
            }
        }
        return;
    }
    for r in 0..rows {
        for (c, &x) in src.row(r).iter().enumerate() {
            dst[c * LANES + r] = x;
        }
    }
}

/// `src` with rows padded to a multiple of [`LANES`] elements: `src` itself when its width
/// already is one, else a copy in `dst` (padding columns zero, rows `padded(cols)` apart).
pub fn padded_rows<'a, T: Float>(src: Rows<'a, T>, dst: &'a mut [T]) -> Rows<'a, T> {
    let (rows, cols) = (src.rows, src.cols);
    let width = padded(cols);
    if width == cols {
        return src;
    }
    for (r, out) in dst.chunks_exact_mut(width).take(rows).enumerate() {
        out[..cols].copy_from_slice(src.row(r));
        out[cols..].fill(T::ZERO);
    }
    Rows::new(&dst[..rows * width], rows, width, width)
}

/// Writes `src` (`rows × cols`) transposed into `dst` (`cols × rows`).
pub fn transpose<T: Float>(src: &[T], rows: usize, cols: usize, dst: &mut [T]) {
    for r in 0..rows {
        for c in 0..cols {
            dst[c * rows + r] = src[r * cols + c];
        }
    }
}

/// `acc += x · b`, lane by lane (one vector fused multiply-add).
#[inline(always)]
fn axpy<T: Float>(acc: &mut [T; LANES], x: T, b: &[T; LANES]) {
    for l in 0..LANES {
        acc[l] = x.fused_mul_add(b[l], acc[l]);
    }
}

/// The `LANES`-wide chunk of `data` starting at `at`.
#[inline(always)]
fn chunk<T: Float>(data: &[T], at: usize) -> &[T; LANES] {
    data[at..at + LANES].try_into().expect("LANES-wide chunk")
}

/// Writes `alpha · acc[..dst.len()]` into `dst`.
#[inline(always)]
fn store<T: Float>(dst: &mut [T], acc: &[T; LANES], alpha: T) {
    for (o, &s) in dst.iter_mut().zip(acc) {
        *o = alpha * s;
    }
}

/// `out[i·n + j] = alpha · Σ_c a[i][c] · bt[c·LANES + j]` for `i < a.rows`, `j < n`
/// (`n ≤ LANES`; `bt` from [`transpose_padded`], `a.cols` rows of it).
pub fn a_bt<T: Float>(a: Rows<'_, T>, bt: &[T], n: usize, alpha: T, out: &mut [T]) {
    debug_assert!(n <= LANES);
    let (rows, inner) = (a.rows, a.cols);
    let bt = &bt[..inner * LANES];
    let mut i = 0;
    while i + 4 <= rows {
        let (r0, r1, r2, r3) = (a.row(i), a.row(i + 1), a.row(i + 2), a.row(i + 3));
        let (mut c0, mut c1, mut c2, mut c3) = (
            [T::ZERO; LANES],
            [T::ZERO; LANES],
            [T::ZERO; LANES],
            [T::ZERO; LANES],
        );
        for c in 0..inner {
            let b = chunk(bt, c * LANES);
            axpy(&mut c0, r0[c], b);
            axpy(&mut c1, r1[c], b);
            axpy(&mut c2, r2[c], b);
            axpy(&mut c3, r3[c], b);
        }
        store(&mut out[i * n..][..n], &c0, alpha);
        store(&mut out[(i + 1) * n..][..n], &c1, alpha);
        store(&mut out[(i + 2) * n..][..n], &c2, alpha);
        store(&mut out[(i + 3) * n..][..n], &c3, alpha);
        i += 4;
    }
    while i < rows {
        let mut c0 = [T::ZERO; LANES];
        for (c, &x) in a.row(i).iter().enumerate() {
            axpy(&mut c0, x, chunk(bt, c * LANES));
        }
        store(&mut out[i * n..][..n], &c0, alpha);
        i += 1;
    }
}

/// `out[i·cols + c] = alpha · Σ_j coef[i·n + j] · b[j][c]` for `i < rows`, `c < cols`,
/// `j < n = b.rows` (`b` from [`padded_rows`]: its width a multiple of [`LANES`], of which
/// the first `cols` are written).
pub fn c_b<T: Float>(
    coef: &[T],
    rows: usize,
    b: Rows<'_, T>,
    cols: usize,
    alpha: T,
    out: &mut [T],
) {
    let (n, width, stride) = (b.rows, b.cols, b.stride);
    debug_assert!(width % LANES == 0 && width >= cols);
    let b = b.raw();
    for c0 in (0..width).step_by(LANES) {
        // `c0 < cols`: the width is `cols` rounded up to a multiple of LANES.
        let w = LANES.min(cols - c0);
        let mut i = 0;
        while i + 4 <= rows {
            let r0 = &coef[i * n..][..n];
            let r1 = &coef[(i + 1) * n..][..n];
            let r2 = &coef[(i + 2) * n..][..n];
            let r3 = &coef[(i + 3) * n..][..n];
            let (mut a0, mut a1, mut a2, mut a3) = (
                [T::ZERO; LANES],
                [T::ZERO; LANES],
                [T::ZERO; LANES],
                [T::ZERO; LANES],
            );
            for j in 0..n {
                let row = chunk(b, j * stride + c0);
                axpy(&mut a0, r0[j], row);
                axpy(&mut a1, r1[j], row);
                axpy(&mut a2, r2[j], row);
                axpy(&mut a3, r3[j], row);
            }
            store(&mut out[i * cols + c0..][..w], &a0, alpha);
            store(&mut out[(i + 1) * cols + c0..][..w], &a1, alpha);
            store(&mut out[(i + 2) * cols + c0..][..w], &a2, alpha);
            store(&mut out[(i + 3) * cols + c0..][..w], &a3, alpha);
            i += 4;
        }
        while i < rows {
            let r0 = &coef[i * n..][..n];
            let mut a0 = [T::ZERO; LANES];
            for (j, &x) in r0.iter().enumerate() {
                axpy(&mut a0, x, chunk(b, j * stride + c0));
            }
            store(&mut out[i * cols + c0..][..w], &a0, alpha);
            i += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(len: usize, seed: usize) -> Vec<f64> {
        (0..len)
            .map(|i| (((i + seed) * 7919) % 101) as f64 / 50.0 - 1.0)
            .collect()
    }

    #[test]
    fn a_bt_matches_the_definition() {
        for (rows, inner, n, stride) in [
            (1, 1, 1, 1),
            (5, 3, 7, 4),
            (12, 16, 12, 64),
            (9, 20, 16, 20),
            (4, 17, 2, 30),
        ] {
            let (a, b) = (values(rows * stride, 1), values(n * inner, 2));
            let a_rows = Rows::new(&a, rows, inner, stride);
            let mut bt = vec![0.0; inner * LANES];
            transpose_padded(Rows::new(&b, n, inner, inner), &mut bt);
            let mut out = vec![0.0; rows * n];
            a_bt(a_rows, &bt, n, 0.5, &mut out);
            for i in 0..rows {
                for j in 0..n {
                    let want: f64 = (0..inner)
                        .map(|c| a[i * stride + c] * b[j * inner + c])
                        .sum();
                    let got = out[i * n + j];
                    assert!(
                        (got - 0.5 * want).abs() < 1e-12,
                        "{rows}×{inner}×{n}: {got} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn c_b_matches_the_definition() {
        for (rows, n, cols, stride) in [
            (1, 1, 1, 1),
            (5, 3, 7, 9),
            (12, 12, 16, 128),
            (9, 16, 20, 20),
            (6, 2, 33, 40),
        ] {
            let (coef, b) = (values(rows * n, 3), values(n * stride, 4));
            let mut scratch = vec![9.0; n * padded(cols)];
            let bp = padded_rows(Rows::new(&b, n, cols, stride), &mut scratch);
            let mut out = vec![0.0; rows * cols];
            c_b(&coef, rows, bp, cols, 2.0, &mut out);
            for i in 0..rows {
                for c in 0..cols {
                    let want: f64 = (0..n).map(|j| coef[i * n + j] * b[j * stride + c]).sum();
                    let got = out[i * cols + c];
                    assert!((got - 2.0 * want).abs() < 1e-12, "{rows}×{n}×{cols}");
                }
            }
        }
    }

    #[test]
    fn transpose_round_trips() {
        let src = values(15, 5);
        let mut t = vec![0.0; 15];
        let mut back = vec![0.0; 15];
        transpose(&src, 3, 5, &mut t);
        transpose(&t, 5, 3, &mut back);
        assert_eq!(src, back);
        assert_eq!(t[3], src[1]); // row 0, column 1 → row 1, column 0
    }
}
