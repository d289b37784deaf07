//! A from-scratch tensor engine with reverse-mode automatic differentiation.
//!
//! - [`Tensor`]: contiguous row-major storage of any rank, shared copy-on-write, with
//!   zero-copy faer views for matrix products.
//! - [`Tape`] and [`Var`]: ops on vars compute eagerly and append nodes to an append-only
//!   tape; [`Tape::backward`] walks it once in reverse and returns the leaves' [`Gradients`].
//!   A tape per step keeps parameter tensors alive across steps while each step's graph is
//!   dropped with its tape; [`Tape::no_grad`] records nothing.
//! - Every differentiable op's rule sits in one match in `backward.rs`; kernels on raw
//!   buffers live in [`kernels`]; external fused ops plug in through [`CustomOp`].
//! - [`gradcheck`]: the public finite-difference checker every crate's tests reuse.
//!
//! Everything is generic over [`Float`] (`f32` to train, `f64` to check gradients).
//!
//! ```
//! use autograd::{Tape, Tensor};
//! let tape = Tape::<f64>::new();
//! let x = tape.leaf(Tensor::from_vec(vec![1.0, 2.0, 3.0], &[3]));
//! let y = x.mul(&x).sum_all(); // Σ x²
//! let grads = tape.backward(&y);
//! assert_eq!(grads.get(&x).unwrap().data(), &[2.0, 4.0, 6.0]);
//! ```

mod backward;
pub mod element;
pub mod gradcheck;
pub mod kernels;
mod op;
mod ops;
pub mod shape;
mod tape;
mod tensor;
mod var;

pub use element::Float;
pub use op::CustomOp;
pub use tape::{Gradients, NodeId, Tape};
pub use tensor::Tensor;
pub use var::Var;
