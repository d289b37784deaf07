//! Windows played backwards in time: a training augmentation (a walk run in reverse is a walk
//! too, with the future as its past).
//!
//! A reversed window is cut from the time-reversed recording over the same frames as a forward
//! window, so it has the same targets (present in every frame either way) and its context
//! agents are the ones seen in *its* observed frames — the forward window's last frames, read
//! in reverse — including agents that the forward window leaves out because they appear only
//! in its future. Nothing of a forward window's future reaches the forward window's inputs:
//! the reversed window is a different training example, never an input of the forward one,
//! and it is only ever made from training recordings.

use crate::error::DataError;
use crate::track::{Recording, Row};
#[cfg(doc)]
use crate::window::windows_of;
use crate::window::{Window, WindowConfig, cut};

/// `recording` with time running backwards: frame `f` becomes `−f` (saturating: a frame id
/// of `i64::MIN` cannot be negated, and [`reversed_partners`] then refuses the pairing
/// rather than train on a wrong order), rows ordered by the new frame then agent (the
/// [`Recording`] order).
pub fn time_reversed(recording: &Recording) -> Recording {
    let mut rows: Vec<Row> = recording
        .rows
        .iter()
        .map(|r| Row {
            frame: r.frame.saturating_neg(),
            ..*r
        })
        .collect();
    rows.sort_by_key(|r| (r.frame, r.agent));
    Recording {
        path: recording.path.clone(),
        rows,
    }
}

/// The windows of `recording` played backwards, in the order of [`windows_of`]'s forward
/// windows: element `i` covers the frames of forward window `i`, listed in the order they
/// are played (descending frame ids).
pub fn reversed_windows_of(recording: &Recording, config: &WindowConfig) -> Vec<Window> {
    cut(recording, config, true)
}

/// For every forward window of `recordings` (the windows [`crate::window::windows`] cuts,
/// given as `forward`), the same frames played backwards.
///
/// # Errors
/// [`DataError::Invalid`] if `forward` is not what `recordings` cut with `config` (another
/// count, file, frame span or target set at some index): a reversed window must pair with
/// its forward window.
pub fn reversed_partners(
    forward: &[Window],
    recordings: &[Recording],
    config: &WindowConfig,
) -> Result<Vec<Window>, DataError> {
    let reversed: Vec<Window> = recordings
        .iter()
        .flat_map(|r| reversed_windows_of(r, config))
        .collect();
    if reversed.len() != forward.len() {
        return Err(DataError::Invalid {
            message: format!(
                "time reversal: {} reversed windows for {} forward ones",
                reversed.len(),
                forward.len()
            ),
        });
    }
    for (i, (f, r)) in forward.iter().zip(&reversed).enumerate() {
        let same_frames = f.frames.iter().rev().eq(r.frames.iter());
        let same_targets = f.targets().map(|a| a.id).eq(r.targets().map(|a| a.id));
        if f.file != r.file || !same_frames || !same_targets {
            return Err(DataError::Invalid {
                message: format!(
                    "time reversal: window {i} ({} from frame {}) has no reversed partner",
                    f.file,
                    f.start_frame()
                ),
            });
        }
    }
    Ok(reversed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::window::{Protocol, windows};
    use std::path::PathBuf;

    fn config() -> WindowConfig {
        WindowConfig {
            obs: 2,
            pred: 2,
            stride: 1,
            min_targets: 1,
            protocol: Protocol::Sgan,
        }
    }

    /// Agent 1 walks frames 0..6 along x; agent 2 appears at frame 2 and leaves after 3;
    /// agent 3 appears at frame 4.
    fn recording() -> Recording {
        let mut rows = Vec::new();
        for f in 0..6 {
            rows.push(Row {
                frame: f * 10,
                agent: 1,
                x: f as f64,
                y: 0.0,
            });
            if (2..=3).contains(&f) {
                rows.push(Row {
                    frame: f * 10,
                    agent: 2,
                    x: 0.0,
                    y: f as f64,
                });
            }
            if f >= 4 {
                rows.push(Row {
                    frame: f * 10,
                    agent: 3,
                    x: -(f as f64),
                    y: 1.0,
                });
            }
        }
        Recording {
            path: PathBuf::from("walk.txt"),
            rows,
        }
    }

    #[test]
    fn reversed_windows_pair_with_forward_ones_and_run_backwards() {
        let rec = recording();
        let forward = windows(std::slice::from_ref(&rec), &config()).unwrap();
        let back = reversed_partners(&forward, std::slice::from_ref(&rec), &config()).unwrap();
        assert_eq!(forward.len(), 3);
        assert_eq!(back.len(), 3);
        // Window 2 covers frames 20..50: forward, agent 3 (first seen at frame 40, in the
        // future) is left out; backwards it is seen at frames 50 and 40, its observed ones.
        let f = &forward[2];
        let b = &back[2];
        assert_eq!(f.frames, vec![20, 30, 40, 50]);
        assert_eq!(b.frames, vec![50, 40, 30, 20]);
        assert_eq!(
            f.agents.iter().map(|a| a.id).collect::<Vec<_>>(),
            vec![1, 2]
        );
        assert_eq!(
            b.agents.iter().map(|a| a.id).collect::<Vec<_>>(),
            vec![1, 3]
        );
        // The target's positions run backwards.
        let walk = |w: &Window| -> Vec<f64> {
            w.agents[0]
                .positions
                .iter()
                .map(|p| p.unwrap()[0])
                .collect()
        };
        assert_eq!(walk(f), vec![2.0, 3.0, 4.0, 5.0]);
        assert_eq!(walk(b), vec![5.0, 4.0, 3.0, 2.0]);
        assert!(b.agents[0].target && !b.agents[1].target);
    }

    #[test]
    fn chunks_with_a_stride_pair_over_the_same_frames() {
        let rec = recording();
        let chunks = WindowConfig {
            stride: 4,
            ..config()
        };
        let forward = windows(std::slice::from_ref(&rec), &chunks).unwrap();
        let back = reversed_partners(&forward, std::slice::from_ref(&rec), &chunks).unwrap();
        assert_eq!(forward.len(), 1);
        assert_eq!(back[0].frames, vec![30, 20, 10, 0]);
    }

    #[test]
    fn forward_windows_of_other_recordings_have_no_partner() {
        let rec = recording();
        let forward = windows(std::slice::from_ref(&rec), &config()).unwrap();
        let mut other = rec.clone();
        other.path = PathBuf::from("other.txt");
        let e = reversed_partners(&forward, &[other], &config()).unwrap_err();
        assert!(e.to_string().contains("walk.txt from frame 0"), "{e}");
        let e = reversed_partners(&forward[1..], &[rec], &config()).unwrap_err();
        assert!(e.to_string().contains("3 reversed windows for 2"), "{e}");
    }
}
