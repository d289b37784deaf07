//! Trajectory datasets turned into prediction windows, plus the baselines and metrics every
//! table carries.
//!
//! - Readers: ETH/UCY in the Social-GAN leave-one-out layout ([`eth_ucy`]). Every malformed
//!   line is a [`DataError`] naming the file and line.
//! - Windows by protocol ([`window`]): Social-GAN's `sgan` cut and the `strict` variant;
//!   target agents (present in every frame) and context agents (seen in some observed frame).
//! - [`metrics`]: top-1, per-agent and joint min-over-K ADE/FDE, the one implementation;
//!   [`baseline`]: constant velocity and least-squares linear.
//! - [`stats`]: what `rankformer data stats` prints.
//!
//! Still to come (issue "trajdata"): UTE and generic CSV readers, the merge-zone simulator,
//! motion-state features, batching and the scene cache.

pub mod baseline;
mod error;
pub mod eth_ucy;
pub mod metrics;
pub mod stats;
mod track;
pub mod window;

pub use error::DataError;
pub use track::{Recording, Row};

/// The environment variable that points at the datasets root (`<root>/eth_ucy/...`).
pub const DATA_ENV: &str = "RANKFORMER_DATA";
