//! Cutting recordings into prediction windows by an evaluation protocol
//! (`../shared/design/protocol.md`).

use std::collections::BTreeMap;

use serde::Serialize;

use crate::error::DataError;
use crate::track::Recording;

/// How windows are cut.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// Social-GAN's: `obs + pred` consecutive entries of the sorted distinct frame ids,
    /// stride 1, even where the list jumps over a gap in time.
    Sgan,
    /// As `sgan`, but only over frames that are consecutive in time (one frame step apart).
    Strict,
}

impl Protocol {
    /// The label printed with every figure.
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Sgan => "sgan",
            Protocol::Strict => "strict",
        }
    }
}

/// Window settings.
#[derive(Clone, Copy, Debug)]
pub struct WindowConfig {
    /// Observed frames (8 for ETH/UCY).
    pub obs: usize,
    /// Predicted frames (12 for ETH/UCY).
    pub pred: usize,
    /// Cutting protocol.
    pub protocol: Protocol,
    /// A window counts only with at least this many target agents (2 in the sgan protocol).
    pub min_targets: usize,
    /// Entries between window starts: 1 for ETH/UCY, `obs + pred` for the paper's
    /// non-overlapping vehicle chunks.
    pub stride: usize,
}

impl Default for WindowConfig {
    fn default() -> Self {
        Self {
            obs: 8,
            pred: 12,
            protocol: Protocol::Sgan,
            min_targets: 2,
            stride: 1,
        }
    }
}

impl WindowConfig {
    /// The paper's vehicle chunks: `seconds_obs` observed and `seconds_pred` predicted at
    /// `step` seconds a frame, non-overlapping, over consecutive frames, every vehicle present
    /// throughout scored and the others (entering or leaving inside the chunk) kept as masked
    /// context.
    pub fn vehicle_chunks(seconds_obs: f64, seconds_pred: f64, step: f64) -> Self {
        let obs = (seconds_obs / step).round() as usize;
        let pred = (seconds_pred / step).round() as usize;
        Self {
            obs,
            pred,
            protocol: Protocol::Strict,
            min_targets: 1,
            stride: obs + pred,
        }
    }

    /// Frames per window.
    pub fn len(&self) -> usize {
        self.obs + self.pred
    }

    /// Whether a window would hold no frame.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One agent of a window.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WindowAgent {
    /// Agent id in its file.
    pub id: i64,
    /// Position in each frame of the window, `None` where absent.
    pub positions: Vec<Option<[f64; 2]>>,
    /// Present in every frame of the window: scored.
    pub target: bool,
}

/// One prediction window: frames `frames` of file `file`, with its target agents and the
/// context agents seen in at least one observed frame.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Window {
    /// File name of the recording.
    pub file: String,
    /// Frame ids of the window, `obs + pred` of them.
    pub frames: Vec<i64>,
    /// Targets and context agents, by ascending id.
    pub agents: Vec<WindowAgent>,
}

impl Window {
    /// The first frame id.
    pub fn start_frame(&self) -> i64 {
        self.frames[0]
    }

    /// The target agents.
    pub fn targets(&self) -> impl Iterator<Item = &WindowAgent> {
        self.agents.iter().filter(|a| a.target)
    }

    /// One window per target agent holding that agent alone (its neighbours removed): the
    /// same targets, scored the same way, but with no one to interact with. Comparing a
    /// model's metrics on these with its metrics on the full windows measures what the
    /// neighbours contribute.
    pub fn isolated_targets(&self) -> impl Iterator<Item = Window> + '_ {
        self.targets().map(|a| Window {
            file: self.file.clone(),
            frames: self.frames.clone(),
            agents: vec![a.clone()],
        })
    }
}

/// Cuts one recording into windows.
pub fn windows_of(recording: &Recording, config: &WindowConfig) -> Vec<Window> {
    cut(recording, config, false)
}

/// The windows of [`windows_of`], or with `reversed` the same frame spans (same order, same
/// targets) cut from the time-reversed recording ([`crate::reversal`]).
pub(crate) fn cut(recording: &Recording, config: &WindowConfig, reversed: bool) -> Vec<Window> {
    let len = config.len();
    if len == 0 || recording.frames().len() < len {
        return Vec::new();
    }
    let flipped;
    let recording = if reversed {
        flipped = crate::reversal::time_reversed(recording);
        &flipped
    } else {
        recording
    };
    let frames = recording.frames();
    let step = recording.frame_step().unwrap_or(1);
    // Row ranges per distinct frame (rows are sorted by frame).
    let mut starts = Vec::with_capacity(frames.len() + 1);
    let mut i = 0;
    for &f in &frames {
        starts.push(i);
        while i < recording.rows.len() && recording.rows[i].frame == f {
            i += 1;
        }
    }
    starts.push(recording.rows.len());
    let name = recording.name();
    let mut out = Vec::new();
    for forward_k in (0..=frames.len() - len).step_by(config.stride.max(1)) {
        // Reversed, the span over the forward window's frames starts at the mirrored index.
        let k = if reversed {
            frames.len() - len - forward_k
        } else {
            forward_k
        };
        let span = &frames[k..k + len];
        if config.protocol == Protocol::Strict && span[len - 1] - span[0] != (len as i64 - 1) * step
        {
            continue;
        }
        let mut agents: BTreeMap<i64, Vec<Option<[f64; 2]>>> = BTreeMap::new();
        for t in 0..len {
            for row in &recording.rows[starts[k + t]..starts[k + t + 1]] {
                if t >= config.obs && !agents.contains_key(&row.agent) {
                    continue; // first seen in the future: neither context nor target
                }
                agents.entry(row.agent).or_insert_with(|| vec![None; len])[t] =
                    Some([row.x, row.y]);
            }
        }
        let agents: Vec<WindowAgent> = agents
            .into_iter()
            .map(|(id, positions)| {
                let target = positions.iter().all(Option::is_some);
                WindowAgent {
                    id,
                    positions,
                    target,
                }
            })
            .collect();
        if agents.iter().filter(|a| a.target).count() >= config.min_targets.max(1) {
            out.push(Window {
                file: name.clone(),
                // Reversed frame ids are negated; the window lists the original ids, in the
                // order they are played.
                frames: span
                    .iter()
                    .map(|&f| if reversed { f.saturating_neg() } else { f })
                    .collect(),
                agents,
            });
        }
    }
    out
}

/// Cuts every recording, in order.
///
/// # Errors
/// [`DataError::Invalid`] if the window is longer than every recording, [`DataError::Empty`]
/// if no window qualifies.
pub fn windows(recordings: &[Recording], config: &WindowConfig) -> Result<Vec<Window>, DataError> {
    if config.obs < 2 || config.pred == 0 {
        return Err(DataError::Invalid {
            message: format!(
                "a window needs at least 2 observed and 1 predicted frame (got {} + {})",
                config.obs, config.pred
            ),
        });
    }
    let longest = recordings
        .iter()
        .map(|r| r.frames().len())
        .max()
        .unwrap_or(0);
    if longest < config.len() {
        return Err(DataError::Invalid {
            message: format!(
                "no file has {} frames for a {}+{} window (the longest has {longest})",
                config.len(),
                config.obs,
                config.pred
            ),
        });
    }
    let all: Vec<Window> = recordings
        .iter()
        .flat_map(|r| windows_of(r, config))
        .collect();
    if all.is_empty() {
        return Err(DataError::Empty {
            message: format!(
                "no {}+{} window has {} target agents",
                config.obs, config.pred, config.min_targets
            ),
        });
    }
    Ok(all)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::Row;
    use std::path::PathBuf;

    fn rec(rows: &[(i64, i64)]) -> Recording {
        Recording {
            path: PathBuf::from("r.txt"),
            rows: rows
                .iter()
                .map(|&(frame, agent)| Row {
                    frame,
                    agent,
                    x: frame as f64,
                    y: agent as f64,
                })
                .collect(),
        }
    }

    #[test]
    fn targets_context_and_future_only_agents() {
        // Frames 0..=4 step 1; window 2+3.
        let mut rows = vec![];
        for f in 0..5 {
            rows.push((f, 1));
            rows.push((f, 2));
        }
        rows.push((1, 3)); // context: observed once
        rows.push((3, 4)); // future only: dropped
        rows.sort();
        let cfg = WindowConfig {
            obs: 2,
            pred: 3,
            protocol: Protocol::Sgan,
            min_targets: 2,
            stride: 1,
        };
        let w = windows_of(&rec(&rows), &cfg);
        assert_eq!(w.len(), 1);
        let ids: Vec<(i64, bool)> = w[0].agents.iter().map(|a| (a.id, a.target)).collect();
        assert_eq!(ids, vec![(1, true), (2, true), (3, false)]);
        assert_eq!(
            w[0].agents[2].positions,
            vec![None, Some([1.0, 3.0]), None, None, None]
        );
    }

    #[test]
    fn strict_skips_windows_over_gaps_that_sgan_keeps() {
        let mut rows = vec![];
        for f in [0, 10, 20, 50, 60] {
            rows.push((f, 1));
            rows.push((f, 2));
        }
        let r = rec(&rows);
        let sgan = WindowConfig {
            obs: 2,
            pred: 1,
            protocol: Protocol::Sgan,
            min_targets: 2,
            stride: 1,
        };
        let strict = WindowConfig {
            protocol: Protocol::Strict,
            ..sgan
        };
        let starts = |c: &WindowConfig| {
            windows_of(&r, c)
                .iter()
                .map(|w| w.start_frame())
                .collect::<Vec<_>>()
        };
        assert_eq!(starts(&sgan), vec![0, 10, 20]);
        assert_eq!(starts(&strict), vec![0]);
    }

    #[test]
    fn too_long_a_window_is_an_error() {
        let r = rec(&[(0, 1), (1, 1)]);
        let e = windows(&[r], &WindowConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("no file has 20 frames"), "{e}");
    }
}
