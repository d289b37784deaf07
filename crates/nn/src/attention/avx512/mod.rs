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

//! Files: `transpose.rs` (the panels), `products.rs` (the four products), `softmax.rs` (the
//! fused score kernels and their exp).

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

mod products;
mod softmax;
mod transpose;

pub use products::{a_bt, c_b, ct_b};
pub use softmax::{ScoreTerms, scores_probabilities, scores_softmax};
pub use transpose::transpose_panels;

/// What the tests of every file share (and the AVX2 kernels' tests).
#[cfg(test)]
pub(super) mod testing {
    /// Deterministic values in `[-1, 1]`.
    pub fn values(len: usize, seed: usize) -> Vec<f32> {
        (0..len)
            .map(|i| (((i + seed) * 7919) % 101) as f32 / 50.0 - 1.0)
            .collect()
    }

    /// Agreement with an f64 reference within f32 rounding of the sums.
    pub fn close(got: f32, want: f64) -> bool {
        (got as f64 - want).abs() <= 1e-5 * (1.0 + want.abs())
    }
}
