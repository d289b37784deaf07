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
    /// The loss or the gradient norm stopped being finite, or the loss blew up far above
    /// its start.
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
/// A step whose loss exceeds this multiple of the run's first step's loss has blown up
/// (finite, but the weights are lost): training stops with [`TrainError::NonFinite`]. The
/// loss is a sum of distances and a cross-entropy, so a healthy run stays below its start.
pub const BLOW_UP_FACTOR: f64 = 1000.0;

/// [`TrainError::NonFinite`] when `loss` is more than [`BLOW_UP_FACTOR`] times `first` (the
/// run's first loss).
pub(super) fn check_blow_up(
    loss: f64,
    first: f64,
    step: u64,
    epoch: u64,
) -> Result<(), TrainError> {
    if loss > BLOW_UP_FACTOR * first.abs().max(f64::MIN_POSITIVE) {
        return Err(TrainError::NonFinite {
            step,
            epoch,
            what: format!("loss {loss:.3e}, over {BLOW_UP_FACTOR}× the first step's {first:.3e}"),
        });
    }
    Ok(())
}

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
