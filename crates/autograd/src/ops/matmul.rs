//! Matrix products.

use crate::element::Float;
use crate::kernels::matmul::{linear, linear_relu_linear, matmul};
use crate::op::Op;
use crate::var::Var;

impl<T: Float> Var<T> {
    /// `self @ other` over the last two dimensions; leading (batch) dimensions broadcast.
    ///
    /// # Panics
    /// If either operand has rank below 2, the inner dimensions differ, or the batch
    /// dimensions do not broadcast; the message names both shapes.
    #[track_caller]
    pub fn matmul(&self, other: &Var<T>) -> Var<T> {
        self.matmul_t(other, false, false)
    }

    /// `op(self) @ op(other)`, where `op` transposes the last two dimensions when the flag
    /// is set. The transposes are free: faer reads the stored matrices through transposed
    /// views.
    ///
    /// # Panics
    /// As [`Var::matmul`].
    #[track_caller]
    pub fn matmul_t(&self, other: &Var<T>, transpose_self: bool, transpose_other: bool) -> Var<T> {
        let value = matmul(self.value(), other.value(), transpose_self, transpose_other);
        self.tape().record(&[self, other], value, || Op::MatMul {
            a: self.value().clone(),
            b: other.value().clone(),
            ta: transpose_self,
            tb: transpose_other,
        })
    }

    /// `self Wᵀ + b` for `self` `[rows, in]`, `weight` `[out, in]`, `bias` `[out]`: a
    /// linear layer in one op (the bias is where the product accumulates, not a second pass).
    ///
    /// # Panics
    /// If the shapes do not fit; the message names them.
    #[track_caller]
    pub fn linear(&self, weight: &Var<T>, bias: &Var<T>) -> Var<T> {
        let value = linear(self.value(), weight.value(), bias.value(), false);
        self.tape()
            .record(&[self, weight, bias], value, || Op::Linear {
                x: self.value().clone(),
                w: weight.value().clone(),
                relu_out: None,
            })
    }

    /// `max(self Wᵀ + b, 0)`: [`Var::linear`] followed by ReLU in the same pass over each
    /// output block (the hidden layer of a feed-forward network).
    ///
    /// # Panics
    /// As [`Var::linear`].
    #[track_caller]
    pub fn linear_relu(&self, weight: &Var<T>, bias: &Var<T>) -> Var<T> {
        let value = linear(self.value(), weight.value(), bias.value(), true);
        self.tape()
            .record(&[self, weight, bias], value.clone(), || Op::Linear {
                x: self.value().clone(),
                w: weight.value().clone(),
                relu_out: Some(value),
            })
    }

    /// `relu(self·W1ᵀ + b1)·W2ᵀ + b2`. On a tape that records, the two layers as
    /// [`Var::linear_relu`] and [`Var::linear`] (what backward needs); on a no-grad tape, one
    /// fused pass that keeps no hidden rows ([`linear_relu_linear`]), with the same bits.
    ///
    /// # Panics
    /// As [`linear_relu_linear`].
    #[track_caller]
    pub fn linear_relu_linear(
        &self,
        (w1, b1): (&Var<T>, &Var<T>),
        (w2, b2): (&Var<T>, &Var<T>),
    ) -> Var<T> {
        if self.tape().is_recording() {
            return self.linear_relu(w1, b1).linear(w2, b2);
        }
        let value = linear_relu_linear(
            self.value(),
            (w1.value(), b1.value()),
            (w2.value(), b2.value()),
        );
        self.tape().constant(value)
    }
}
