//! Multi-head attention with projections: self- and cross-attention, per-head additive bias,
//! key-padding mask.

use autograd::{Float, Tensor, Var};
use rand::Rng;

use crate::attention::{AttentionKernel, AttentionOutput, attention};
use crate::init::Init;
use crate::linear::Linear;
use crate::params::{Binding, ParamStore};

/// Multi-head attention: `{name}.q` projects the queries, `{name}.kv` the keys and values in
/// one GEMM (`[2·d, d]`, keys first), `{name}.o` the concatenated heads.
#[derive(Clone, Debug)]
pub struct MultiHeadAttention {
    q: Linear,
    kv: Linear,
    o: Linear,
    heads: usize,
    dim: usize,
    kernel: AttentionKernel,
}

/// The optional inputs of an attention call.
#[derive(Clone, Copy, Default)]
pub struct AttentionArgs<'a, T: Float> {
    /// Keys and values come from here (`[N, Lk, d]`) instead of the queries (cross-attention).
    pub memory: Option<&'a Var<T>>,
    /// Additive bias broadcastable to `[N, heads, Lq, Lk]`; it receives gradients.
    pub bias: Option<&'a Var<T>>,
    /// Key padding `[N, Lk]`, `true` = absent key.
    pub key_padding: Option<&'a Tensor<bool>>,
    /// Return the attention probabilities `[N, heads, Lq, Lk]`.
    pub return_weights: bool,
}

/// What an attention call shows an interpreter (the paper's impact `I_ij = ||α_ij·v_j||`).
#[derive(Clone, Debug)]
pub struct AttentionTrace<T: Float> {
    /// The attention probabilities α, `[n, heads, Lq, Lk]`.
    pub weights: Tensor<T>,
    /// The norm of each key's value vector per head, `||v_j^h||`, `[n, heads, Lk]`.
    pub value_norms: Tensor<T>,
}

/// The result of [`MultiHeadAttention::forward_grid`].
pub struct GridAttentionOutput<T: Float> {
    /// `[R, d]`, one row per token.
    pub out: Var<T>,
    /// α and `||v||` on the grid, when requested.
    pub trace: Option<AttentionTrace<T>>,
}

/// Where the rows of a packed token matrix `[R, d]` sit in an attention grid of `n`
/// sequences × `len` positions: per-token work (projections, norms, FFN) runs on the `R`
/// real tokens only, and only the attention core sees the padded grid.
#[derive(Clone, Debug)]
pub struct TokenGrid {
    /// Sequences.
    pub n: usize,
    /// Positions per sequence.
    pub len: usize,
    /// Per grid cell (`n·len`, row-major): the token row it holds. Empty cells name any row
    /// (they must be masked as keys; their query outputs are dropped, so no gradient flows
    /// through them).
    pub cell_rows: Vec<usize>,
    /// Per token row: its grid cell.
    pub row_cells: Vec<usize>,
}

impl TokenGrid {
    /// Checks that the maps fit `rows` tokens.
    ///
    /// # Panics
    /// If a map points outside the grid or the token matrix.
    #[track_caller]
    pub fn check(&self, rows: usize) {
        assert!(
            self.cell_rows.len() == self.n * self.len
                && self.cell_rows.iter().all(|&r| r < rows)
                && self.row_cells.len() == rows
                && self.row_cells.iter().all(|&c| c < self.n * self.len),
            "TokenGrid: maps for a {}×{} grid do not fit {rows} tokens",
            self.n,
            self.len
        );
    }
}

impl MultiHeadAttention {
    /// Creates the projections for width `dim` split into `heads` heads.
    ///
    /// # Panics
    /// If `dim` is not a multiple of `heads`.
    #[track_caller]
    pub fn new<T: Float, R: Rng + ?Sized>(
        store: &mut ParamStore<T>,
        name: &str,
        dim: usize,
        heads: usize,
        kernel: AttentionKernel,
        rng: &mut R,
    ) -> Self {
        assert!(
            heads > 0 && dim.is_multiple_of(heads),
            "MultiHeadAttention: width {dim} does not split into {heads} heads"
        );
        let init = Init::XavierUniform { gain: 1.0 };
        Self {
            q: Linear::new(store, &format!("{name}.q"), dim, dim, true, init, rng),
            kv: Linear::new(store, &format!("{name}.kv"), dim, 2 * dim, true, init, rng),
            o: Linear::new(store, &format!("{name}.o"), dim, dim, true, init, rng),
            heads,
            dim,
            kernel,
        }
    }

    /// Number of heads.
    pub fn heads(&self) -> usize {
        self.heads
    }

    /// Uses another attention kernel (same parameters).
    pub fn set_kernel(&mut self, kernel: AttentionKernel) {
        self.kernel = kernel;
    }

    /// Attends from `x` (`[N, Lq, d]`) to itself or to `args.memory`.
    ///
    /// # Panics
    /// If `x` or the memory is not `[N, L, d]`, or the bias or padding mask does not fit.
    #[track_caller]
    pub fn forward<T: Float>(
        &self,
        p: &Binding<T>,
        x: &Var<T>,
        args: AttentionArgs<'_, T>,
    ) -> AttentionOutput<T> {
        let memory = args.memory.unwrap_or(x);
        let (xs, ms) = (x.shape(), memory.shape());
        assert!(
            xs.len() == 3
                && ms.len() == 3
                && xs[0] == ms[0]
                && xs[2] == self.dim
                && ms[2] == self.dim,
            "MultiHeadAttention: queries {xs:?} and memory {ms:?} must be [N, L, {}] with equal N",
            self.dim
        );
        let (n, lk) = (xs[0], ms[1]);
        let mask = args.key_padding.map(|m| {
            assert_eq!(
                m.shape(),
                [n, lk],
                "MultiHeadAttention: key padding {:?} is not [{n}, {lk}]",
                m.shape()
            );
            m.reshape(&[n, 1, 1, lk])
        });
        let (q, kv) = (self.q.forward(p, x), self.kv.forward(p, memory));
        // The core reads heads where the projections wrote them.
        let core = attention(
            self.kernel,
            &q,
            &kv,
            self.heads,
            args.bias,
            mask.as_ref(),
            args.return_weights,
        );
        AttentionOutput {
            out: self.o.forward(p, &core.out),
            weights: core.weights,
        }
    }

    /// Self-attention over packed tokens `x` `[R, d]` laid out by `grid`: projections on
    /// the `R` tokens, the attention core on the `[n, H, len, len]` grid (`bias`
    /// broadcastable to it, `key_padding` `[n, len]` with `true` = absent, which must cover
    /// every empty cell). Returns `[R, d]`, and with `trace` the probabilities and value
    /// norms on the grid.
    ///
    /// # Panics
    /// If shapes or the grid do not fit.
    #[track_caller]
    pub fn forward_grid<T: Float>(
        &self,
        p: &Binding<T>,
        x: &Var<T>,
        grid: &TokenGrid,
        bias: Option<&Var<T>>,
        key_padding: &Tensor<bool>,
        trace: bool,
    ) -> GridAttentionOutput<T> {
        let xs = x.shape();
        assert!(
            xs.len() == 2 && xs[1] == self.dim,
            "MultiHeadAttention::forward_grid: tokens {xs:?} must be [R, {}]",
            self.dim
        );
        grid.check(xs[0]);
        let (n, l) = (grid.n, grid.len);
        assert_eq!(
            key_padding.shape(),
            [n, l],
            "MultiHeadAttention::forward_grid: key padding {:?} is not [{n}, {l}]",
            key_padding.shape()
        );
        let mask = key_padding.reshape(&[n, 1, 1, l]);
        let q = self
            .q
            .forward(p, x)
            .index_select(0, &grid.cell_rows)
            .reshape(&[n, l, self.dim]);
        let kv = self
            .kv
            .forward(p, x)
            .index_select(0, &grid.cell_rows)
            .reshape(&[n, l, 2 * self.dim]);
        let core = attention(self.kernel, &q, &kv, self.heads, bias, Some(&mask), trace);
        let trace = core.weights.map(|weights| AttentionTrace {
            weights,
            value_norms: packed_value_norms(kv.value(), self.heads),
        });
        let merged = core
            .out
            .reshape(&[n * l, self.dim])
            .index_select(0, &grid.row_cells);
        GridAttentionOutput {
            out: self.o.forward(p, &merged),
            trace,
        }
    }
}

/// `||v||` per head of packed keys and values `[n, L, 2 · heads · d_head]` (values in the
/// second half of each row): `[n, heads, L]`.
fn packed_value_norms<T: Float>(kv: &Tensor<T>, heads: usize) -> Tensor<T> {
    let s = kv.shape();
    let (n, l, width) = (s[0], s[1], s[2] / 2);
    let dh = width / heads;
    let data = kv.data();
    Tensor::from_fn(&[n, heads, l], |i| {
        let (b, h, j) = (i / (heads * l), i / l % heads, i % l);
        let at = (b * l + j) * 2 * width + width + h * dh;
        data[at..at + dh]
            .iter()
            .fold(T::ZERO, |acc, &x| acc + x * x)
            .sqrt()
    })
}
