//! Why training stopped before its end.

use std::path::PathBuf;

use super::checkpoint::CheckpointError;

/// A training failure; each names what to look at.
#[derive(Debug)]
pub enum TrainError {
    /// The configuration is invalid or contradicts the run being resumed.
    Config(String),
    /// A split has nothing to train or validate on.
    EmptySplit(String),
    /// The loss or the gradient norm stopped being finite.
    NonFinite {
        /// Optimiser step (1-based) that produced it.
        step: u64,
        /// Epoch (0-based).
        epoch: u64,
        /// What was not finite, with its value.
        what: String,
    },
    /// A checkpoint could not be written or read.
    Checkpoint(CheckpointError),
    /// The run directory is held by another process (`nn::fs::DirLock`).
    Busy(String),
    /// A run file could not be written.
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

impl std::fmt::Display for TrainError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Config(m) => write!(f, "config: {m}"),
            Self::EmptySplit(m) => write!(f, "{m}"),
            Self::NonFinite { step, epoch, what } => write!(
                f,
                "training diverged: {what} at step {step} (epoch {epoch}); lower train.lr or \
                 train.clip_norm, or check the data"
            ),
            Self::Checkpoint(e) => e.fmt(f),
            Self::Busy(m) => write!(f, "{m}"),
            Self::Io { path, source } => write!(f, "{}: {source}", path.display()),
        }
    }
}

impl std::error::Error for TrainError {}

/// The divergence check of every training loop: `loss` (named, with its value) must be
/// finite; then `grads` are clipped to the global norm `clip`, which must be finite too.
///
/// # Errors
/// [`TrainError::NonFinite`] naming `step` (1-based) and `epoch` (0-based).
pub(super) fn clip_checked(
    grads: &mut [autograd::Tensor<f32>],
    clip: f64,
    (name, loss): (&str, f64),
    step: u64,
    epoch: u64,
) -> Result<(), TrainError> {
    let diverged = |what: String| TrainError::NonFinite { step, epoch, what };
    if !loss.is_finite() {
        return Err(diverged(format!("non-finite {name} {loss}")));
    }
    let norm = nn::optim::clip_grad_norm(grads, clip);
    if !norm.is_finite() {
        return Err(diverged(format!("non-finite gradient norm {norm}")));
    }
    Ok(())
}

impl From<CheckpointError> for TrainError {
    fn from(e: CheckpointError) -> Self {
        Self::Checkpoint(e)
    }
}
