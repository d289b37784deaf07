//! Dataset statistics: what `rankformer data stats` reports per part.

use serde::Serialize;

use crate::track::Recording;
use crate::window::{WindowConfig, windows_of};

/// Statistics of one file.
#[derive(Clone, Debug, Serialize)]
pub struct FileStats {
    /// File name.
    pub file: String,
    /// Observation rows.
    pub rows: usize,
    /// Distinct agents.
    pub agents: usize,
    /// Distinct frames.
    pub frames: usize,
    /// Most common frame-id step.
    pub frame_step: Option<i64>,
    /// Jumps larger than the step.
    pub gaps: usize,
    /// Windows under the protocol.
    pub windows: usize,
    /// Target agents over those windows.
    pub targets: usize,
}

/// Statistics of a part (several files).
#[derive(Clone, Debug, Serialize)]
pub struct PartStats {
    /// Protocol of the window counts.
    pub protocol: String,
    /// Observed + predicted frames.
    pub obs: usize,
    /// Predicted frames.
    pub pred: usize,
    /// Number of files.
    pub files: usize,
    /// Rows over all files.
    pub rows: usize,
    /// Agents over all files (ids are per file).
    pub agents: usize,
    /// Windows over all files.
    pub windows: usize,
    /// Target agents over all windows.
    pub targets: usize,
    /// Per file.
    pub per_file: Vec<FileStats>,
}

/// Computes the statistics of a part.
pub fn part_stats(recordings: &[Recording], config: &WindowConfig) -> PartStats {
    let per_file: Vec<FileStats> = recordings
        .iter()
        .map(|r| {
            let w = windows_of(r, config);
            FileStats {
                file: r.name(),
                rows: r.rows.len(),
                agents: r.agents().len(),
                frames: r.frames().len(),
                frame_step: r.frame_step(),
                gaps: r.gaps().len(),
                windows: w.len(),
                targets: w.iter().map(|w| w.targets().count()).sum(),
            }
        })
        .collect();
    PartStats {
        protocol: config.protocol.name().to_string(),
        obs: config.obs,
        pred: config.pred,
        files: per_file.len(),
        rows: per_file.iter().map(|f| f.rows).sum(),
        agents: per_file.iter().map(|f| f.agents).sum(),
        windows: per_file.iter().map(|f| f.windows).sum(),
        targets: per_file.iter().map(|f| f.targets).sum(),
        per_file,
    }
}
