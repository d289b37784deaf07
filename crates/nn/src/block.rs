//! The pre-LayerNorm ("sandwich") Transformer block, over any one axis of a `[.., L, d]`
//! tensor.

use autograd::{Float, Tensor, Var};
use rand::Rng;

use crate::attention::AttentionKernel;
use crate::dropout::dropout;
use crate::mha::{AttentionArgs, GridAttentionOutput, MultiHeadAttention, TokenGrid};
use crate::mlp::{Activation, FeedForward, feed_forward};
use crate::norm::LayerNorm;
use crate::params::{Binding, ParamStore};

/// Sizes of a block.
#[derive(Clone, Copy, Debug)]
pub struct BlockConfig {
    /// Model width `d`.
    pub dim: usize,
    /// Attention heads.
    pub heads: usize,
    /// Hidden width of the feed-forward network.
    pub ffn: usize,
    /// Feed-forward nonlinearity.
    pub activation: Activation,
    /// Attention kernel.
    pub kernel: AttentionKernel,
    /// Whether the block also cross-attends to a memory.
    pub cross: bool,
    /// Residual dropout: the rate at which each sub-layer's output (attention, cross-attention,
    /// feed-forward) is dropped before it is added to the stream, in training only
    /// ([`crate::dropout::dropout`]). 0: none.
    pub dropout: f64,
}

/// `x += D(MHA(LN(x))); [x += D(CrossMHA(LN(x), memory));] x += D(FFN(LN(x)))`, `D` the
/// residual dropout of [`BlockConfig::dropout`] (the identity outside training).
///
/// Parameters: `{name}.ln1`, `{name}.attn`, (`{name}.lnc`, `{name}.cattn`), `{name}.ln2`,
/// `{name}.ffn`.
#[derive(Clone, Debug)]
pub struct AttentionBlock {
    ln1: LayerNorm,
    attn: MultiHeadAttention,
    cross: Option<(LayerNorm, MultiHeadAttention)>,
    ln2: LayerNorm,
    ffn: FeedForward,
    dropout: f64,
}

/// The optional inputs of a block, in the flattened `[N, L, ..]` layout of the attended axis.
#[derive(Clone, Copy, Default)]
pub struct BlockArgs<'a, T: Float> {
    /// Self-attention bias broadcastable to `[N, heads, L, L]`.
    pub bias: Option<&'a Var<T>>,
    /// Self-attention key padding `[N, L]`, `true` = absent.
    pub key_padding: Option<&'a Tensor<bool>>,
    /// Cross-attention memory `[N, Lm, d]` (blocks built with `cross`).
    pub memory: Option<&'a Var<T>>,
    /// Cross-attention bias broadcastable to `[N, heads, L, Lm]`.
    pub memory_bias: Option<&'a Var<T>>,
    /// Memory padding `[N, Lm]`.
    pub memory_padding: Option<&'a Tensor<bool>>,
    /// Return the self-attention probabilities.
    pub return_weights: bool,
}

/// The block's output and, when asked, its self-attention probabilities `[N, heads, L, L]`.
pub struct BlockOutput<T: Float> {
    /// Same shape as the input.
    pub out: Var<T>,
    /// Self-attention probabilities in the flattened layout.
    pub weights: Option<Tensor<T>>,
}

impl AttentionBlock {
    /// Creates a block.
    pub fn new<T: Float, R: Rng + ?Sized>(
        store: &mut ParamStore<T>,
        name: &str,
        config: BlockConfig,
        rng: &mut R,
    ) -> Self {
        let BlockConfig {
            dim,
            heads,
            ffn,
            activation,
            kernel,
            cross,
            dropout,
        } = config;
        assert!(
            (0.0..1.0).contains(&dropout),
            "AttentionBlock {name}: dropout {dropout} is not in [0, 1)"
        );
        Self {
            ln1: LayerNorm::new(store, &format!("{name}.ln1"), dim),
            attn: MultiHeadAttention::new(store, &format!("{name}.attn"), dim, heads, kernel, rng),
            cross: cross.then(|| {
                (
                    LayerNorm::new(store, &format!("{name}.lnc"), dim),
                    MultiHeadAttention::new(
                        store,
                        &format!("{name}.cattn"),
                        dim,
                        heads,
                        kernel,
                        rng,
                    ),
                )
            }),
            ln2: LayerNorm::new(store, &format!("{name}.ln2"), dim),
            ffn: feed_forward(store, &format!("{name}.ffn"), dim, ffn, activation, rng),
            dropout,
        }
    }

    /// Switches the attention kernel of every attention in the block.
    pub fn set_kernel(&mut self, kernel: AttentionKernel) {
        self.attn.set_kernel(kernel);
        if let Some((_, c)) = &mut self.cross {
            c.set_kernel(kernel);
        }
    }

    /// Runs the block with attention along `axis` of `x` (`[.., L, .., d]`, `axis` not the
    /// last). The attended axis is moved next to `d` and the others folded into `N`; biases
    /// and masks are given in that flattened layout (`N` = product of the other leading
    /// dimensions, in their original order).
    ///
    /// # Panics
    /// If `axis` is the feature axis or out of range, or a bias or mask does not fit.
    #[track_caller]
    pub fn forward<T: Float>(
        &self,
        p: &Binding<T>,
        x: &Var<T>,
        axis: isize,
        args: BlockArgs<'_, T>,
    ) -> BlockOutput<T> {
        let rank = x.rank();
        let axis = autograd::shape::normalize_axis("AttentionBlock", axis, rank);
        assert!(
            axis + 1 < rank,
            "AttentionBlock: axis {axis} of {:?} is the feature axis",
            x.shape()
        );
        let mut perm: Vec<usize> = (0..rank - 1).filter(|&a| a != axis).collect();
        perm.extend([axis, rank - 1]);
        let moved = x.permute(&perm);
        let moved_shape = moved.shape().to_vec();
        let (l, d) = (moved_shape[rank - 2], moved_shape[rank - 1]);
        let n = moved.value().numel() / (l * d).max(1);
        let h = moved.reshape(&[n, l, d]);

        let attended = self.attn.forward(
            p,
            &self.ln1.forward(p, &h),
            AttentionArgs {
                memory: None,
                bias: args.bias,
                key_padding: args.key_padding,
                return_weights: args.return_weights,
            },
        );
        let mut h = h.add(&dropout(p, &attended.out, self.dropout));
        if let Some((lnc, cattn)) = &self.cross {
            let Some(memory) = args.memory else {
                panic!("AttentionBlock: a cross-attention block needs a memory")
            };
            let crossed = cattn.forward(
                p,
                &lnc.forward(p, &h),
                AttentionArgs {
                    memory: Some(memory),
                    bias: args.memory_bias,
                    key_padding: args.memory_padding,
                    return_weights: false,
                },
            );
            h = h.add(&dropout(p, &crossed.out, self.dropout));
        }
        let fed = self.ffn.forward(p, &self.ln2.forward(p, &h));
        let h = h.add(&dropout(p, &fed, self.dropout));
        let inverse = autograd::kernels::layout::inverse_permutation(&perm);
        BlockOutput {
            out: h.reshape(&moved_shape).permute(&inverse),
            weights: attended.weights,
        }
    }

    /// The block over packed tokens `x` `[R, d]` laid out by `grid` (self-attention only):
    /// `x += MHA(LN x)` with the core on the grid, `x += FFN(LN x)` on the `R` tokens. With
    /// `trace`, also the attention's probabilities and value norms.
    ///
    /// # Panics
    /// If this is a cross-attention block, or shapes do not fit.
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
        assert!(
            self.cross.is_none(),
            "AttentionBlock::forward_grid: cross-attention blocks need a memory"
        );
        let attended =
            self.attn
                .forward_grid(p, &self.ln1.forward(p, x), grid, bias, key_padding, trace);
        let h = x.add(&dropout(p, &attended.out, self.dropout));
        let fed = self.ffn.forward(p, &self.ln2.forward(p, &h));
        GridAttentionOutput {
            out: h.add(&dropout(p, &fed, self.dropout)),
            trace: attended.trace,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Mode;
    use autograd::Tape;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn run(dropout: f64, mode: Mode) -> Vec<f32> {
        let mut store = ParamStore::<f32>::new();
        let config = BlockConfig {
            dim: 8,
            heads: 2,
            ffn: 16,
            activation: crate::Activation::Relu,
            kernel: AttentionKernel::Fused,
            cross: false,
            dropout,
        };
        let block = AttentionBlock::new(&mut store, "b", config, &mut ChaCha8Rng::seed_from_u64(3));
        let tape = Tape::new();
        let p = store.bind(&tape, mode);
        let x = tape.leaf(Tensor::from_fn(&[2, 5, 8], |i| (i as f32 * 0.37).sin()));
        block
            .forward(&p, &x, 1, BlockArgs::default())
            .out
            .value()
            .data()
            .to_vec()
    }

    #[test]
    fn residual_dropout_acts_in_training_only_and_follows_the_seed() {
        let plain = run(0.0, Mode::Eval);
        assert_eq!(
            run(0.5, Mode::Eval),
            plain,
            "dropout changed an inference pass"
        );
        assert_eq!(
            run(0.0, Mode::Train { seed: 1 }),
            plain,
            "rate 0 changed training"
        );
        let dropped = run(0.5, Mode::Train { seed: 1 });
        assert_ne!(dropped, plain, "rate 0.5 left training unchanged");
        assert_eq!(
            run(0.5, Mode::Train { seed: 1 }),
            dropped,
            "same seed, other masks"
        );
        assert_ne!(
            run(0.5, Mode::Train { seed: 2 }),
            dropped,
            "other seed, same masks"
        );
    }
}
