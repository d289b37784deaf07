//! Training: configuration, the resumable loop, checkpoints and the run directory.

pub mod balance;
pub mod checkpoint;
pub mod collective;
mod config;
mod error;
pub(crate) mod pass;
mod ranker_tune;
mod run_dir;
pub(crate) mod shard_pools;
mod state;
mod trainer;

pub use collective::{Collective, SingleProcess};
pub use config::{RunConfig, Selection, TrainConfig, WinnerMixing};
pub use error::{BLOW_UP_FACTOR, TrainError};
pub use ranker_tune::{
    RANKER_PREFIX, RankerSelect, RankerTuneConfig, RankerTuneEpoch, RankerTuned, tune_ranker,
};
pub use run_dir::RunDir;
pub use state::{EpochRecord, TrainState};
pub use trainer::{Event, TrainData, TrainSummary, train, train_on};
