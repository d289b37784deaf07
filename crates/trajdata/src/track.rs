//! Observations of agents over frames, as read from one file.

use std::path::PathBuf;

/// One observation: agent `agent` at `(x, y)` in frame `frame`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row {
    /// Frame id.
    pub frame: i64,
    /// Agent id.
    pub agent: i64,
    /// Position x (dataset units, metres for ETH/UCY).
    pub x: f64,
    /// Position y.
    pub y: f64,
}

/// Every observation of one file, ordered by frame then agent.
#[derive(Clone, Debug)]
pub struct Recording {
    /// Where the rows came from.
    pub path: PathBuf,
    /// The observations.
    pub rows: Vec<Row>,
}

impl Recording {
    /// The file name (what reports and prediction files call the recording).
    pub fn name(&self) -> String {
        self.path.file_name().map_or_else(
            || self.path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        )
    }

    /// The distinct frame ids, ascending.
    pub fn frames(&self) -> Vec<i64> {
        let mut f: Vec<i64> = self.rows.iter().map(|r| r.frame).collect();
        f.dedup();
        f
    }

    /// The distinct agent ids, ascending.
    pub fn agents(&self) -> Vec<i64> {
        let mut a: Vec<i64> = self.rows.iter().map(|r| r.agent).collect();
        a.sort_unstable();
        a.dedup();
        a
    }

    /// The most common difference between consecutive distinct frame ids (the frame step),
    /// or `None` with fewer than two frames.
    pub fn frame_step(&self) -> Option<i64> {
        let frames = self.frames();
        let mut diffs: Vec<i64> = frames.windows(2).map(|w| w[1] - w[0]).collect();
        diffs.sort_unstable();
        let mut best = None;
        let mut i = 0;
        while i < diffs.len() {
            let j = diffs[i..].iter().take_while(|&&d| d == diffs[i]).count();
            if best.is_none_or(|(_, n)| j > n) {
                best = Some((diffs[i], j));
            }
            i += j;
        }
        best.map(|(d, _)| d)
    }

    /// Gaps: consecutive distinct frames further apart than the frame step, as
    /// `(frame before, frame after)`.
    pub fn gaps(&self) -> Vec<(i64, i64)> {
        let Some(step) = self.frame_step() else {
            return Vec::new();
        };
        self.frames()
            .windows(2)
            .filter(|w| w[1] - w[0] != step)
            .map(|w| (w[0], w[1]))
            .collect()
    }
}
