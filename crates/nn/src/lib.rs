//! Neural-network building blocks on [`autograd`].
//!
//! This crate will hold (issue "nn"): Linear, LayerNorm, MLP and FFN layers, learnable
//! embeddings, sinusoidal positional encoding, dropout, the pre-LayerNorm attention block,
//! hand-written fused multi-head attention with per-head additive bias and key-padding
//! masks, AdamW with warm-up and cosine decay, gradient clipping, and named parameters
//! saved as safetensors. None of it exists yet.
