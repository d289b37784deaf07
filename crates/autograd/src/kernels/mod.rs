//! Raw-buffer kernels: the forward computations and the pieces backward rules are made of.
//!
//! Kernels take and return [`Tensor`](crate::Tensor)s and never touch the tape.

pub mod elementwise;
pub mod layer_norm;
pub mod layout;
pub mod matmul;
pub mod output;
pub mod reduce;
pub mod softmax;

/// Element count above which elementwise work is split across rayon threads.
///
/// A judgement, not a tuned figure: 32k f32 elements (128 KiB) take tens of microseconds,
/// well above rayon's few-microsecond wake-up cost, while smaller ops stay on one core.
pub const PARALLEL_MIN_ELEMENTS: usize = 1 << 15;

/// Fixed chunk length for parallel loops whose result must not depend on the thread count.
pub const PARALLEL_CHUNK: usize = 1 << 13;
