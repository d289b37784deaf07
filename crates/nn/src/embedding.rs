//! Learnable embedding vectors and the sinusoidal positional encoding.

use autograd::{Float, Tensor, Var};
use rand::Rng;

use crate::params::{Binding, ParamId, ParamStore};

/// `count` learnable vectors of width `dim` (`{name}`, `[count, dim]`, drawn from N(0, 1) as
/// `torch.randn`); the paper's intention embeddings `e_k` are one of these.
#[derive(Clone, Debug)]
pub struct Embedding {
    table: ParamId,
}

impl Embedding {
    /// Creates the table.
    pub fn new<T: Float, R: Rng + ?Sized>(
        store: &mut ParamStore<T>,
        name: &str,
        count: usize,
        dim: usize,
        rng: &mut R,
    ) -> Self {
        Self {
            table: store.add(name, Tensor::randn(&[count, dim], 1.0, rng), false),
        }
    }

    /// The whole table as a var `[count, dim]`.
    pub fn all<T: Float>(&self, p: &Binding<T>) -> Var<T> {
        p.var(self.table).clone()
    }

    /// Rows `ids` of the table, `[ids.len(), dim]`.
    ///
    /// # Panics
    /// If an id is out of range.
    #[track_caller]
    pub fn lookup<T: Float>(&self, p: &Binding<T>, ids: &[usize]) -> Var<T> {
        p.var(self.table).index_select(0, ids)
    }
}

/// The sinusoidal positional encoding of the paper (and of "Attention is all you need"):
/// `PE(t, 2i) = sin(t / 10000^(2i/d))`, `PE(t, 2i+1) = cos(t / 10000^(2i/d))`, for the
/// positions `t = first, first+1, …` (row `r` holds `t = first + r`). Computed in f64.
pub fn sinusoidal_encoding<T: Float>(positions: usize, dim: usize, first: usize) -> Tensor<T> {
    Tensor::from_fn(&[positions, dim], |f| {
        let (r, c) = (f / dim.max(1), f % dim.max(1));
        let t = (first + r) as f64;
        let two_i = (c - c % 2) as f64;
        let angle = t / 10000f64.powf(two_i / dim as f64);
        T::from_f64(if c % 2 == 0 { angle.sin() } else { angle.cos() })
    })
}
