//! Training: configuration, the resumable loop, checkpoints and the run directory.

pub mod checkpoint;
mod config;
mod error;
mod run_dir;
mod state;
mod trainer;

pub use config::{RunConfig, TrainConfig};
pub use error::TrainError;
pub use run_dir::RunDir;
pub use state::{EpochRecord, TrainState};
pub use trainer::{Event, TrainData, TrainSummary, train};
