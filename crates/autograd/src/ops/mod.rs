//! The differentiable ops, as methods on [`Var`](crate::Var). Each computes its value with a
//! kernel and records a node whose backward rule lives in `backward.rs`.

mod arith;
mod layout;
mod matmul;
mod normalize;
mod reduce;
mod unary;
