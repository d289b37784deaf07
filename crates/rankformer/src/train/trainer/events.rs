//! What a training run reports as it goes, and how it ended.

use crate::train::state::EpochRecord;

/// What the loop reports as it goes (for progress bars and logs).
#[derive(Debug)]
pub enum Event<'a> {
    /// The step count is known: planned from the epochs, or from the measured speed.
    Planned {
        /// Planned optimiser steps.
        total_steps: u64,
        /// Steps per epoch.
        steps_per_epoch: u64,
        /// Measured seconds per step, when planned from a time budget.
        seconds_per_step: Option<f64>,
    },
    /// A step finished.
    Step {
        /// Epoch (0-based).
        epoch: u64,
        /// Steps taken.
        step: u64,
        /// Planned steps (0 while calibrating).
        total_steps: u64,
        /// Total loss of the step.
        loss: f64,
        /// Training windows per second in this session.
        scenes_per_second: f64,
    },
    /// An epoch ended and was validated.
    Epoch {
        /// Its record.
        record: &'a EpochRecord,
        /// Whether it is the best so far (and was saved as `best.safetensors`).
        best: bool,
    },
    /// The time budget ran out before the planned steps.
    BudgetSpent {
        /// Steps taken.
        step: u64,
    },
}

/// How a finished run ended.
#[derive(Clone, Debug)]
pub struct TrainSummary {
    /// Steps taken.
    pub steps: u64,
    /// Epoch records.
    pub history: Vec<EpochRecord>,
    /// Best validation top-1 ADE and its epoch.
    pub best: Option<(f64, u64)>,
    /// Wall seconds of training.
    pub seconds: f64,
    /// Seconds this session spent in optimiser steps (forward, backward, all-reduce, update).
    pub step_seconds: f64,
    /// Of those, seconds in the gradient all-reduce (0 for one process).
    pub reduce_seconds: f64,
    /// Steps this session took.
    pub session_steps: u64,
}
