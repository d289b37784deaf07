//! Dataset statistics: what `rankformer data stats` reports per part.

use serde::Serialize;

use crate::track::Recording;
use crate::window::{Window, WindowConfig, windows_of};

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
    let windows: Vec<Vec<Window>> = recordings.iter().map(|r| windows_of(r, config)).collect();
    part_stats_of_windows(recordings, &windows, config)
}

/// The statistics of a part whose windows are already cut: `windows[i]` are
/// `recordings[i]`'s, by [`windows_of`] under `config`.
///
/// # Panics
/// If the two slices differ in length (a programmer error).
#[track_caller]
pub fn part_stats_of_windows(
    recordings: &[Recording],
    windows: &[Vec<Window>],
    config: &WindowConfig,
) -> PartStats {
    assert_eq!(
        recordings.len(),
        windows.len(),
        "part_stats_of_windows: {} recordings, {} window lists",
        recordings.len(),
        windows.len()
    );
    let per_file: Vec<FileStats> = recordings
        .iter()
        .zip(windows)
        .map(|(r, w)| FileStats {
            file: r.name(),
            rows: r.rows.len(),
            agents: r.agents().len(),
            frames: r.frames().len(),
            frame_step: r.frame_step(),
            gaps: r.gaps().len(),
            windows: w.len(),
            targets: w.iter().map(|w| w.targets().count()).sum(),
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
