//! Training parts: AdamW, gradient clipping, the learning-rate schedule, weight averaging.

mod adamw;
mod average;
mod clip;
mod schedule;

pub use adamw::{AdamW, AdamWConfig};
pub use average::WeightAverage;
pub use clip::clip_grad_norm;
pub use schedule::LrSchedule;
