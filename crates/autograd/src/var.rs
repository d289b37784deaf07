//! `Var<T>`: a tensor value together with its place on a tape.

use crate::element::Float;
use crate::op::{CustomOp, Op};
use crate::tape::{NodeId, Tape};
use crate::tensor::Tensor;

/// A value in a differentiable computation.
///
/// A var is a [`Tensor`] plus, when gradients must flow through it, the id of the tape node
/// that produced it. Ops on vars (the methods in this crate's `ops` modules and the `+ - * /`
/// operators on references) compute the result immediately and record a node for backward.
/// Cloning is cheap (the tensor storage is shared).
#[derive(Clone)]
pub struct Var<T: Float> {
    value: Tensor<T>,
    node: Option<NodeId>,
    tape: Tape<T>,
}

impl<T: Float> Var<T> {
    pub(crate) fn from_parts(value: Tensor<T>, node: Option<NodeId>, tape: Tape<T>) -> Self {
        Self { value, node, tape }
    }

    /// The computed value.
    #[inline]
    pub fn value(&self) -> &Tensor<T> {
        &self.value
    }

    /// The shape of the value.
    #[inline]
    pub fn shape(&self) -> &[usize] {
        self.value.shape()
    }

    /// The rank of the value.
    #[inline]
    pub fn rank(&self) -> usize {
        self.value.rank()
    }

    /// The tape node behind this var, or `None` for a constant.
    #[inline]
    pub fn node(&self) -> Option<NodeId> {
        self.node
    }

    /// Whether gradients flow through this var.
    #[inline]
    pub fn requires_grad(&self) -> bool {
        self.node.is_some()
    }

    /// The tape this var belongs to.
    #[inline]
    pub fn tape(&self) -> &Tape<T> {
        &self.tape
    }

    /// The same value as a constant: gradients stop here (stop-gradient).
    pub fn detach(&self) -> Var<T> {
        Var::from_parts(self.value.clone(), None, self.tape.clone())
    }

    /// A constant on this var's tape (for literals mixed into an expression).
    pub fn constant_like(&self, value: Tensor<T>) -> Var<T> {
        self.tape.constant(value)
    }

    /// Records the output of an op computed outside the engine. `op` receives the output's
    /// gradient in backward and returns the operands' gradients.
    ///
    /// # Panics
    /// If `operands` is empty or they belong to different tapes.
    #[track_caller]
    pub fn custom(
        operands: &[&Var<T>],
        value: Tensor<T>,
        op: impl CustomOp<T> + 'static,
    ) -> Var<T> {
        let Some(first) = operands.first() else {
            panic!("{}: a custom op needs at least one operand", op.name())
        };
        first
            .tape
            .clone()
            .record(operands, value, || Op::Custom(Box::new(op)))
    }
}

impl<T: Float> std::fmt::Debug for Var<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Var(node={:?}, {:?})", self.node, self.value)
    }
}
