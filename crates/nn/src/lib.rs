//! Neural-network building blocks on [`autograd`]: everything RankFormer needs below the
//! model itself.
//!
//! - Parameters live in a [`ParamStore`] under dotted names; each pass binds them to its tape
//!   ([`ParamStore::bind`] → [`Binding`]).
//! - Layers: [`Linear`], [`LayerNorm`], [`Mlp`] and the Transformer feed-forward network,
//!   [`Embedding`], [`sinusoidal_encoding`], [`dropout`].
//! - Attention: the fused kernel and its composed reference ([`attention`]),
//!   [`MultiHeadAttention`] with per-head additive bias and key padding, and the pre-LayerNorm
//!   [`AttentionBlock`] over any axis.
//! - Training: [`optim::AdamW`], [`optim::clip_grad_norm`], [`optim::LrSchedule`]; weights on
//!   disk as safetensors ([`weights`]), written atomically ([`fs::atomic_write`]).

pub mod attention;
pub mod bench;
mod block;
mod dropout;
mod embedding;
pub mod fs;
mod grouped_linear;
mod init;
mod linear;
mod mha;
mod mlp;
mod norm;
pub mod optim;
mod params;
pub mod weights;

pub use attention::{AttentionKernel, AttentionOutput};
pub use block::{AttentionBlock, BlockArgs, BlockConfig, BlockOutput};
pub use dropout::dropout;
pub use embedding::{Embedding, sinusoidal_encoding};
pub use grouped_linear::GroupedLinear;
pub use init::Init;
pub use linear::Linear;
pub use mha::{AttentionArgs, AttentionTrace, GridAttentionOutput, MultiHeadAttention, TokenGrid};
pub use mlp::{Activation, FeedForward, Mlp, feed_forward};
pub use norm::LayerNorm;
pub use params::{Binding, Mode, Param, ParamId, ParamStore};
