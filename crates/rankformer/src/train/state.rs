//! The resumable state of a run besides weights and optimiser moments.

use serde::{Deserialize, Serialize};

/// One row of `metrics.csv`: an epoch (or the final partial epoch) and its validation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// Epoch index (0-based).
    pub epoch: u64,
    /// Optimiser steps taken so far.
    pub step: u64,
    /// Mean total loss over the epoch's steps.
    pub loss: f64,
    /// Mean `L_traj`.
    pub traj_loss: f64,
    /// Mean `L_prob`.
    pub prob_loss: f64,
    /// ε at the epoch's last step.
    pub eps: f64,
    /// Learning rate at the epoch's last step.
    pub lr: f64,
    /// Validation top-1 ADE.
    pub val_top1_ade: f64,
    /// Validation top-1 FDE.
    pub val_top1_fde: f64,
    /// Validation minADE_K.
    pub val_min_ade: f64,
    /// Validation minFDE_K.
    pub val_min_fde: f64,
    /// Wall seconds of training so far (including earlier sessions of a resumed run).
    pub seconds: f64,
}

impl EpochRecord {
    /// The CSV header line.
    pub const HEADER: &'static str = "epoch,step,loss,traj_loss,prob_loss,eps,lr,val_top1_ade,val_top1_fde,val_min_ade,val_min_fde,seconds";

    /// The record as a CSV line.
    pub fn csv_line(&self) -> String {
        format!(
            "{},{},{:.6},{:.6},{:.6},{:.4},{:.6e},{:.4},{:.4},{:.4},{:.4},{:.1}",
            self.epoch,
            self.step,
            self.loss,
            self.traj_loss,
            self.prob_loss,
            self.eps,
            self.lr,
            self.val_top1_ade,
            self.val_top1_fde,
            self.val_min_ade,
            self.val_min_fde,
            self.seconds
        )
    }
}

/// Where a run is: enough, with the weights and optimiser moments, to continue exactly.
///
/// Randomness needs no saved generator: the epoch's order comes from `(seed, epoch)` and each
/// step's augmentation and dropout from `(seed, step)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct TrainState {
    /// Optimiser steps taken.
    pub step: u64,
    /// Current epoch (0-based).
    pub epoch: u64,
    /// Batches of the current epoch already taken.
    pub batch_in_epoch: usize,
    /// Planned optimiser steps (0 while a time budget is still being calibrated).
    pub total_steps: u64,
    /// Wall seconds spent training so far.
    pub seconds: f64,
    /// Sums over the current epoch: loss, traj, prob, steps.
    pub epoch_sums: [f64; 4],
    /// Best validation top-1 ADE so far and its epoch.
    pub best: Option<(f64, u64)>,
    /// Finished epochs.
    pub history: Vec<EpochRecord>,
    /// Whether training has finished.
    pub finished: bool,
    /// Whether a time-budgeted plan was refined after the first epoch.
    #[serde(default)]
    pub replanned: bool,
    /// The loss of the run's first step: a later loss far above it means the run blew up
    /// ([`BLOW_UP_FACTOR`](super::BLOW_UP_FACTOR)).
    #[serde(default)]
    pub first_loss: Option<f64>,
}

impl TrainState {
    /// `metrics.csv` for the epochs so far.
    pub fn metrics_csv(&self) -> String {
        let mut s = String::from(EpochRecord::HEADER);
        s.push('\n');
        for r in &self.history {
            s.push_str(&r.csv_line());
            s.push('\n');
        }
        s
    }
}
