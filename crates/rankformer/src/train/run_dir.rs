//! The files of a run directory.

use std::path::{Path, PathBuf};

/// Paths inside a run directory.
#[derive(Clone, Debug)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// The run directory at `root` (not created here).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The resolved configuration, TOML.
    pub fn config(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    /// One row per epoch.
    pub fn metrics(&self) -> PathBuf {
        self.root.join("metrics.csv")
    }

    /// Weights with the best validation top-1 ADE.
    pub fn best(&self) -> PathBuf {
        self.root.join("best.safetensors")
    }

    /// The resumable checkpoint: weights, optimiser moments, state.
    pub fn last(&self) -> PathBuf {
        self.root.join("last.safetensors")
    }
}
