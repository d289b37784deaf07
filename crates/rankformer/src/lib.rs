//! The RankFormer "propose-then-select" trajectory predictor.
//!
//! This crate will hold (issue "RankFormer"): the encoder with temporal and spatial attention
//! and relative-motion bias, the K-intention trajectory decoder, the path ranker with
//! inter-modal attention, the winner-takes-all loss with ε-greedy mixing, metrics and the
//! training loop. None of it exists yet.
