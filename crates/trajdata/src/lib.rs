//! Trajectory datasets turned into prediction windows, plus the baselines and metrics every
//! table carries.
//!
//! - Readers: ETH/UCY in the Social-GAN leave-one-out layout ([`eth_ucy`]), any CSV/TSV
//!   through a column map ([`csv_reader`]), UTE processed tracks by header name with
//!   resampling and UTE raw pixel boxes ([`ute`]). Every malformed line is a [`DataError`]
//!   naming the file and line.
//! - [`simulator`]: a seeded highway merge zone (IDM car-following, MOBIL lane changes, an
//!   on-ramp that ends) writing the UTE CSV layout.
//! - Windows by protocol ([`window`]): Social-GAN's `sgan` cut and the `strict` variant;
//!   target agents (present in every frame) and context agents (seen in some observed frame).
//! - [`metrics`]: top-1, per-agent and joint min-over-K ADE/FDE, the one implementation;
//!   [`baseline`]: constant velocity and least-squares linear.
//! - [`scene`]: motion states `(x, y, vx, vy, ax, ay, heading)` from observed frames only
//!   (backward differences), agent- or scene-centric; [`batch`]: padded
//!   `[scenes, agents, frames, features]` arrays with masks, an agent cap that drops context
//!   and never targets, seeded shuffles and rotation angles.
//! - [`reversal`]: windows played backwards in time (a training augmentation).
//! - [`pace`]: windows walked at another pace, the same paths faster or slower (a training
//!   augmentation).
//! - [`partial`]: training targets whose future is cut short (agents who leave the view).
//! - [`jitter`]: Gaussian noise on the observed positions before each agent's last one (a
//!   training augmentation).
//! - [`stats`]: what `rankformer data stats` prints; [`speeds`]: the targets' speeds at the
//!   last observed frame, beside the training part's.
//!
//! - [`cache`]: windows cached on disk, keyed by input bytes and settings.
//! - [`spec`]: a dataset and its cut as one value ([`spec::DataSpec`], the binary's data
//!   flags), from which each part's windows follow.

pub mod baseline;
pub mod batch;
pub mod cache;
pub mod csv_reader;
mod error;
pub mod eth_ucy;
pub mod jitter;
pub mod metrics;
pub mod pace;
pub mod partial;
pub mod reversal;
pub mod scene;
pub mod simulator;
pub mod spec;
pub mod speeds;
pub mod stats;
mod track;
pub mod ute;
pub mod window;

pub use error::DataError;
pub use track::{Recording, Row};

/// The environment variable that points at the datasets root (`<root>/eth_ucy/...`).
pub const DATA_ENV: &str = "RANKFORMER_DATA";
