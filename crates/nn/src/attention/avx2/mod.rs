//! AVX2 + FMA kernels for whole pairs of short rows in f32 at the model's head width
//! (`d_head = 16`, two 256-bit vectors per row of `Q`, `K`, `V`, `O`; at most
//! [`MAX_KEYS`] keys): what an AVX2-only CPU runs for the model's temporal, decoder, ranker
//! and spatial attention instead of [`super::small`]'s auto-vectorised loops and faer.
//!
//! The blocks are kept **transposed**, queries along the vector lanes: `Sᵀ[j][i]`, one
//! row of sixteen lanes a key. Then the softmax over the keys of each query is vertical —
//! maximum, shift and sums are lane-wise operations across rows, with no horizontal
//! reduction per query row — and the products read their coefficients as broadcasts:
//! - [`scores_t`]: `Sᵀ = α K Qᵀ` (with `Qᵀ` built by in-register 8 × 8 transposes), also
//!   `dPᵀ = V dOᵀ` in backward;
//! - [`shift_t`], then the engine's own vectorised exp, then [`sums_t`]: the softmax
//!   numerators and `1/Σ`;
//! - [`c_rows`]: `O = α P V` (and `dQ = α dS K`), [`ct_rows`]: `dV = Pᵀ dO` and
//!   `dK = α dSᵀ Q`, four rows of eight accumulators at a time;
//! - [`add_rows_t`] / [`store_rows`]: a pair's bias into the transposed scores and its `dSᵀ`
//!   back out as rows, through 8 × 8 transposes.
//!
//! **The same bits as the generic path.** Every product is the generic code's fused
//! multiply-adds in the generic code's order (over the head width ascending for scores,
//! over the keys or queries ascending for the others, as faer's kernels sum too), the row
//! sums follow the generic code's order for short rows (`sum_slice`) and long ones
//! (`exp_shift_sum`), and the exp is the engine's, so a model
//! trains to the same weights on this path, the generic one and the AVX-512 one (tests in
//! `super::pair`). The caller checks [`available`] first.

//! Files: `transpose.rs` (the 8 × 8 transposes: `Qᵀ`, the bias, `dS`), `products.rs` (the
//! three products), `softmax.rs` (shift and exp, sums, scaling, `dS`).

use std::arch::x86_64::*;

/// The head width these kernels are written for: two vectors.
pub const WIDTH: usize = 16;

/// The most keys a pair may have on this path (a pair's transposed blocks are then
/// `16·⌈Lq/16⌉ · 256` floats, 256 KiB at 256 queries, in L2). Beyond 64 keys the kernels
/// still sum in faer's order (one fused multiply-add chain over the keys), so they keep the
/// generic path's bits (tests at 65–256 keys); on a CPU with AVX-512F such pairs stay on
/// faer's AVX-512 kernels ([`super::path::Path::of`]).
pub const MAX_KEYS: usize = 256;

/// The most keys a pair runs on these kernels on a CPU that also has AVX-512F (beyond, faer,
/// whose AVX-512 GEMMs this path was not measured against).
pub const MAX_KEYS_BESIDE_AVX512: usize = 64;

/// Query lanes of a transposed block row: one block holds up to sixteen queries (rows of
/// `Sᵀ` are `BLOCK` floats apart whatever the block's query count).
pub const BLOCK: usize = 16;

/// Whether this CPU has AVX2 and FMA (std caches the CPUID answers; two atomic loads).
#[inline]
pub fn available() -> bool {
    is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")
}

/// Vectors of eight lanes that `nq` queries need (1 or 2).
#[inline]
fn vectors(nq: usize) -> usize {
    if nq <= 8 { 1 } else { 2 }
}

/// The eight lanes of `src` at `at` (unaligned).
///
/// # Safety
/// `src[at..at + 8]` must be in bounds.
#[inline(always)]
unsafe fn load(src: &[f32], at: usize) -> __m256 {
    debug_assert!(at + 8 <= src.len());
    // SAFETY: the caller guarantees the eight elements are in bounds.
    unsafe { _mm256_loadu_ps(src.as_ptr().add(at)) }
}

/// Stores `v` into `dst[at..at + 8]` (unaligned).
///
/// # Safety
/// `dst[at..at + 8]` must be in bounds.
#[inline(always)]
unsafe fn store(dst: &mut [f32], at: usize, v: __m256) {
    debug_assert!(at + 8 <= dst.len());
    // SAFETY: the caller guarantees the eight elements are in bounds.
    unsafe { _mm256_storeu_ps(dst.as_mut_ptr().add(at), v) }
}

mod products;
mod softmax;
mod transpose;

pub use products::Transposed;
pub use products::{c_rows, ct_rows, scores_t};
pub use softmax::{grad_scores_t, scale_t, shift_t, sums_t};
pub use transpose::{add_rows_t, store_rows};

/// The test values the AVX-512 kernels' tests use.
#[cfg(test)]
use super::avx512::testing;
