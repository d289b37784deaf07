//! The tape: an append-only record of the ops that ran, walked once in reverse by `backward`.

use std::cell::RefCell;
use std::rc::Rc;

use crate::backward::vector_jacobian_products;
use crate::element::Float;
use crate::op::Op;
use crate::tensor::Tensor;
use crate::var::Var;

/// Index of a node on its tape.
pub type NodeId = usize;

/// One recorded op: what it was (with what its backward rule needs) and where its operands
/// came from (`None` for an operand that needs no gradient).
pub(crate) struct Node<T: Float> {
    pub op: Op<T>,
    pub inputs: Vec<Option<NodeId>>,
}

struct TapeInner<T: Float> {
    nodes: Vec<Node<T>>,
    recording: bool,
}

/// A reverse-mode tape.
///
/// Create one per training step: leaves enter with [`Tape::leaf`], every op on a [`Var`] that
/// depends on a leaf appends a node, and [`Tape::backward`] walks the nodes once in reverse.
/// Dropping the tape (and the vars) frees the whole per-step graph, while the parameter
/// tensors, owned elsewhere, persist. Nodes are stored in execution order, so no topological
/// sort is needed. A tape made by [`Tape::no_grad`] records nothing at all.
///
/// Cloning a tape gives another handle to the same record.
pub struct Tape<T: Float>(Rc<RefCell<TapeInner<T>>>);

impl<T: Float> Clone for Tape<T> {
    fn clone(&self) -> Self {
        Self(Rc::clone(&self.0))
    }
}

impl<T: Float> Default for Tape<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Float> Tape<T> {
    /// A tape that records ops for backward.
    pub fn new() -> Self {
        Self(Rc::new(RefCell::new(TapeInner {
            nodes: Vec::new(),
            recording: true,
        })))
    }

    /// A tape for inference: ops compute values and record nothing; no var needs a gradient.
    pub fn no_grad() -> Self {
        Self(Rc::new(RefCell::new(TapeInner {
            nodes: Vec::new(),
            recording: false,
        })))
    }

    /// Whether this tape records ops.
    pub fn is_recording(&self) -> bool {
        self.0.borrow().recording
    }

    /// Number of recorded nodes (leaves included).
    pub fn len(&self) -> usize {
        self.0.borrow().nodes.len()
    }

    /// Whether nothing has been recorded.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether two handles refer to the same tape.
    pub fn same_as(&self, other: &Tape<T>) -> bool {
        Rc::ptr_eq(&self.0, &other.0)
    }

    /// A value that gradients flow to (a parameter or an input to differentiate by).
    /// On a no-grad tape this is the same as [`Tape::constant`].
    pub fn leaf(&self, value: Tensor<T>) -> Var<T> {
        let node = self.push(Op::Leaf, Vec::new());
        Var::from_parts(value, node, self.clone())
    }

    /// A value that needs no gradient (data, masks, targets).
    pub fn constant(&self, value: Tensor<T>) -> Var<T> {
        Var::from_parts(value, None, self.clone())
    }

    /// Appends a node if recording; returns its id.
    fn push(&self, op: Op<T>, inputs: Vec<Option<NodeId>>) -> Option<NodeId> {
        let mut inner = self.0.borrow_mut();
        if !inner.recording {
            return None;
        }
        inner.nodes.push(Node { op, inputs });
        Some(inner.nodes.len() - 1)
    }

    /// Records the result of an op on `operands`. Nothing is recorded when no operand needs a
    /// gradient, so constant-only subgraphs cost nothing on the tape. `make_op` is only called
    /// when a node is recorded, so ops that save tensors for backward save nothing otherwise.
    #[track_caller]
    pub(crate) fn record(
        &self,
        operands: &[&Var<T>],
        value: Tensor<T>,
        make_op: impl FnOnce() -> Op<T>,
    ) -> Var<T> {
        for v in operands {
            assert!(
                v.tape().same_as(self),
                "autograd: the operands of one op come from different tapes"
            );
        }
        let inputs: Vec<Option<NodeId>> = operands.iter().map(|v| v.node()).collect();
        let node = if inputs.iter().any(Option::is_some) {
            self.push(make_op(), inputs)
        } else {
            None
        };
        Var::from_parts(value, node, self.clone())
    }

    /// Back-propagates from a one-element `loss`, returning the gradient of every leaf it
    /// depends on. Gradients of values used more than once are summed. Gradients of
    /// intermediate nodes are freed as soon as they have been propagated.
    ///
    /// # Panics
    /// If `loss` does not hold exactly one element or belongs to another tape.
    #[track_caller]
    pub fn backward(&self, loss: &Var<T>) -> Gradients<T> {
        assert_eq!(
            loss.value().numel(),
            1,
            "backward: loss must hold one element, got shape {:?}",
            loss.shape()
        );
        self.backward_from(loss, Tensor::ones(loss.shape()))
    }

    /// Back-propagates a given gradient of `output` (a vector-Jacobian product, PyTorch's
    /// `output.backward(grad)`), returning the gradients of the leaves.
    ///
    /// # Panics
    /// If `grad`'s shape differs from `output`'s or `output` belongs to another tape.
    #[track_caller]
    pub fn backward_from(&self, output: &Var<T>, grad: Tensor<T>) -> Gradients<T> {
        assert_eq!(
            output.shape(),
            grad.shape(),
            "backward_from: gradient {:?} does not match output {:?}",
            grad.shape(),
            output.shape()
        );
        assert!(
            output.tape().same_as(self),
            "backward: output belongs to another tape"
        );
        let inner = self.0.borrow();
        let mut grads: Vec<Option<Tensor<T>>> = vec![None; inner.nodes.len()];
        let tape = Rc::downgrade(&self.0);
        let Some(root) = output.node() else {
            return Gradients { grads, tape };
        };
        grads[root] = Some(grad);
        for id in (0..=root).rev() {
            let node = &inner.nodes[id];
            if matches!(node.op, Op::Leaf) {
                continue;
            }
            let Some(g) = grads[id].take() else { continue };
            let needs: Vec<bool> = node.inputs.iter().map(Option::is_some).collect();
            let input_grads = vector_jacobian_products(&node.op, &g, &needs);
            for (input, grad) in node.inputs.iter().zip(input_grads) {
                if let (Some(i), Some(grad)) = (input, grad) {
                    accumulate(&mut grads[*i], grad);
                }
            }
        }
        Gradients { grads, tape }
    }
}

/// Adds `grad` into a gradient slot.
fn accumulate<T: Float>(slot: &mut Option<Tensor<T>>, grad: Tensor<T>) {
    match slot {
        None => *slot = Some(grad),
        Some(acc) => {
            assert_eq!(
                acc.shape(),
                grad.shape(),
                "backward: gradient shapes disagree"
            );
            acc.data_mut()
                .iter_mut()
                .zip(grad.data())
                .for_each(|(a, &b)| *a += b);
        }
    }
}

/// The gradients of the leaves one `backward` call reached, on one tape: node ids mean
/// nothing on another, so reading the gradient of another tape's variable panics.
pub struct Gradients<T: Float> {
    grads: Vec<Option<Tensor<T>>>,
    /// The tape `backward` walked. A weak link keeps its allocation (so its address is not
    /// reused while these gradients live) without keeping the recorded ops alive.
    tape: std::rc::Weak<RefCell<TapeInner<T>>>,
}

impl<T: Float> Gradients<T> {
    /// Panics unless `var` was recorded on the tape these gradients come from.
    #[track_caller]
    fn check_tape(&self, var: &Var<T>) {
        assert!(
            std::ptr::eq(self.tape.as_ptr(), Rc::as_ptr(&var.tape().0)),
            "Gradients: the variable {:?} belongs to another tape than the one `backward` walked",
            var.shape()
        );
    }

    /// The gradient of a leaf, or `None` if the loss does not depend on it.
    ///
    /// # Panics
    /// If `var` belongs to another tape.
    #[track_caller]
    pub fn get(&self, var: &Var<T>) -> Option<&Tensor<T>> {
        self.check_tape(var);
        var.node().and_then(|n| self.grads.get(n)?.as_ref())
    }

    /// The gradient of a leaf, zeros if the loss does not depend on it.
    ///
    /// # Panics
    /// If `var` belongs to another tape.
    #[track_caller]
    pub fn get_or_zeros(&self, var: &Var<T>) -> Tensor<T> {
        self.get(var)
            .cloned()
            .unwrap_or_else(|| Tensor::zeros(var.shape()))
    }

    /// Moves a leaf's gradient out.
    ///
    /// # Panics
    /// If `var` belongs to another tape.
    #[track_caller]
    pub fn take(&mut self, var: &Var<T>) -> Option<Tensor<T>> {
        self.check_tape(var);
        var.node().and_then(|n| self.grads.get_mut(n)?.take())
    }
}
