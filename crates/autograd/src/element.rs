//! The floating-point element types the engine computes in.

use std::fmt::{Debug, Display};
use std::iter::Sum;
use std::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

/// A real floating-point element type: `f32` for training, `f64` for gradient checks.
///
/// Everything the kernels need from a scalar is here, so every op is written once and
/// runs in both precisions.
pub trait Float:
    faer::traits::RealField
    + Copy
    + Send
    + Sync
    + Debug
    + Display
    + PartialOrd
    + Default
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + DivAssign
    + Sum
    + 'static
{
    /// Additive identity.
    const ZERO: Self;
    /// Multiplicative identity.
    const ONE: Self;
    /// Positive infinity.
    const INFINITY: Self;
    /// Negative infinity (the value of a masked attention logit).
    const NEG_INFINITY: Self;
    /// Machine epsilon.
    const EPSILON: Self;
    /// Converts from `f64`, rounding to the nearest representable value.
    fn from_f64(x: f64) -> Self;
    /// Converts to `f64` exactly.
    fn to_f64(self) -> f64;
    /// Converts a count to this type.
    fn from_usize(n: usize) -> Self {
        Self::from_f64(n as f64)
    }
    /// `e^self`.
    fn exp(self) -> Self;
    /// `e^x` for every element of a slice, in place. `-inf` gives exactly 0. For `f32` this
    /// is a branch-free polynomial (Cephes `expf`, within 2 ulp) that the compiler vectorises;
    /// for `f64` it is the standard library's `exp`, so gradient checks see exact values.
    fn exp_slice(xs: &mut [Self]) {
        xs.iter_mut().for_each(|x| *x = x.exp());
    }
    /// `x ← e^(x − shift)` for every element, returning the sum of the results (one pass: the
    /// softmax numerator and denominator together). `-inf` gives 0. Vectorised for `f32`.
    fn exp_shift_sum(xs: &mut [Self], shift: Self) -> Self {
        let mut sum = Self::ZERO;
        for x in xs.iter_mut() {
            *x = (*x - shift).exp();
            sum += *x;
        }
        sum
    }
    /// `self · a + b` with one rounding (a fused multiply-add instruction where the target
    /// has one, as it does under this workspace's `target-cpu=native` on any FMA machine).
    fn fused_mul_add(self, a: Self, b: Self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// `self^p`.
    fn powf(self, p: Self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// Hyperbolic tangent.
    fn tanh(self) -> Self;
    /// The Gauss error function.
    fn erf(self) -> Self;
    /// `true` unless NaN or infinite.
    fn is_finite(self) -> bool;
    /// `true` if NaN.
    fn is_nan(self) -> bool;
    /// The larger of two values (NaN-propagating is not guaranteed).
    fn max(self, other: Self) -> Self {
        if other > self { other } else { self }
    }
    /// The smaller of two values.
    fn min(self, other: Self) -> Self {
        if other < self { other } else { self }
    }
}

macro_rules! impl_float {
    ($t:ty, $erf:path, $exp_slice:path) => {
        impl_float!(@impl $t, $erf,
            #[inline] fn exp_slice(xs: &mut [Self]) { $exp_slice(xs) }
            #[inline] fn exp_shift_sum(xs: &mut [Self], shift: Self) -> Self { exp_shift_sum_f32(xs, shift) });
    };
    ($t:ty, $erf:path) => {
        impl_float!(@impl $t, $erf,);
    };
    (@impl $t:ty, $erf:path, $($extra:item)*) => {
        impl Float for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const INFINITY: Self = <$t>::INFINITY;
            const NEG_INFINITY: Self = <$t>::NEG_INFINITY;
            const EPSILON: Self = <$t>::EPSILON;
            #[inline]
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            #[inline]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline]
            fn exp(self) -> Self {
                <$t>::exp(self)
            }
            #[inline]
            fn fused_mul_add(self, a: Self, b: Self) -> Self {
                <$t>::mul_add(self, a, b)
            }
            #[inline]
            fn ln(self) -> Self {
                <$t>::ln(self)
            }
            #[inline]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline]
            fn powf(self, p: Self) -> Self {
                <$t>::powf(self, p)
            }
            #[inline]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline]
            fn tanh(self) -> Self {
                <$t>::tanh(self)
            }
            #[inline]
            fn erf(self) -> Self {
                $erf(self)
            }
            #[inline]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline]
            fn is_nan(self) -> bool {
                <$t>::is_nan(self)
            }
            $($extra)*
        }
    };
}

impl_float!(f32, libm::erff, exp_slice_f32);
impl_float!(f64, libm::erf);

/// Vectorisable `expf` (Cephes): `e^x = 2^n · e^r` with `n = round(x·log2 e)`, `|r| ≤ ln2/2`,
/// `e^r` by a degree-5 minimax polynomial, `2^n` built in the exponent bits. Inputs below
/// `-87.3` (including `-inf`) give 0; above `88.7` give `+inf`; NaN stays NaN.
#[inline(always)]
fn exp_f32(v: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const LO: f32 = -87.336_55;
    const HI: f32 = 88.722_83;
    // Round to nearest by the 1.5·2²³ trick: `round` would be a libm call that blocks
    // vectorisation.
    const SHIFTER: f32 = 12_582_912.0;
    // Fused multiply-adds throughout (one instruction and one rounding each under this
    // workspace's `target-cpu=native`): a third fewer operations than separate `*` and `+`.
    let c = v.clamp(LO, HI);
    let k = c.mul_add(LOG2E, SHIFTER);
    let n = k - SHIFTER;
    let r = n.mul_add(-LN2_LO, n.mul_add(-LN2_HI, c));
    let r2 = r * r;
    let p = 1.987_569_1e-4f32
        .mul_add(r, 1.398_199_9e-3)
        .mul_add(r, 8.333_452e-3)
        .mul_add(r, 4.166_579_6e-2)
        .mul_add(r, 1.666_666_5e-1)
        .mul_add(r, 0.5);
    let e = p.mul_add(r2, r) + 1.0;
    // 2^n from the integer sitting in k's low mantissa bits (k = 1.5·2²³ + n), in integer
    // lanes: an `as i32` cast would be a saturating scalar conversion per lane.
    let scale = f32::from_bits(k.to_bits().wrapping_sub(0x4B40_0000).wrapping_add(127) << 23);
    let y = e * scale;
    // Independent selects (no else-if chain) so loops stay vectorised.
    let y = if v < LO { 0.0 } else { y };
    let y = if v > HI { f32::INFINITY } else { y };
    if v.is_nan() { v } else { y }
}

/// Vectorisable `expf` (Cephes) over a slice: `e^x = 2^n · e^r` with `n = round(x·log2 e)`,
/// `|r| ≤ ln2/2`, `e^r` by a degree-5 minimax polynomial, `2^n` built in the exponent bits.
/// Inputs below `-87.3` (including `-inf`) give 0; above `88.7` give `+inf`; NaN stays NaN.
#[inline]
fn exp_slice_f32(xs: &mut [f32]) {
    let mut chunks = xs.chunks_exact_mut(16);
    for c in &mut chunks {
        for x in c.iter_mut() {
            *x = exp_f32(*x);
        }
    }
    let rest = chunks.into_remainder();
    if !rest.is_empty() {
        let mut pad = [0.0f32; 16];
        pad[..rest.len()].copy_from_slice(rest);
        for x in pad.iter_mut() {
            *x = exp_f32(*x);
        }
        rest.copy_from_slice(&pad[..rest.len()]);
    }
}

/// `x ← e^(x − shift)` and the sum, sixteen lanes at a time (fixed order, so deterministic).
#[inline]
fn exp_shift_sum_f32(xs: &mut [f32], shift: f32) -> f32 {
    let mut acc = [0.0f32; 16];
    let mut chunks = xs.chunks_exact_mut(16);
    for c in &mut chunks {
        for l in 0..16 {
            c[l] = exp_f32(c[l] - shift);
            acc[l] += c[l];
        }
    }
    // The tail goes through the same sixteen lanes, padded with -inf (which gives 0), so short
    // rows (the model's 8 and 12 keys) are vectorised too.
    let rest = chunks.into_remainder();
    if !rest.is_empty() {
        let mut pad = [f32::NEG_INFINITY; 16];
        pad[..rest.len()].copy_from_slice(rest);
        for l in 0..16 {
            pad[l] = exp_f32(pad[l] - shift);
            acc[l] += pad[l];
        }
        rest.copy_from_slice(&pad[..rest.len()]);
    }
    let mut width = 8;
    while width > 0 {
        for l in 0..width {
            acc[l] += acc[l + width];
        }
        width /= 2;
    }
    acc[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_matches_std_within_2_ulp() {
        let mut worst = 0.0f64;
        let inputs: Vec<f32> = (0..200_001)
            .map(|i| -87.0 + i as f32 * (175.0 / 200_000.0))
            .collect();
        let mut ys = inputs.clone();
        f32::exp_slice(&mut ys);
        for (&x, &y) in inputs.iter().zip(&ys) {
            let want = (x as f64).exp();
            worst = worst.max(((y as f64 - want) / want).abs());
        }
        assert!(worst < 2.5e-7, "worst relative error {worst}");
        let mut special = [f32::NEG_INFINITY, -100.0, 0.0, 100.0, f32::NAN];
        f32::exp_slice(&mut special);
        assert_eq!(&special[..4], &[0.0, 0.0, 1.0, f32::INFINITY]);
        assert!(special[4].is_nan());
    }
}
