//! Windows walked at another pace: a training augmentation (the same paths, every agent
//! faster or slower, the scene's layout unchanged).
//!
//! A paced window at rate `r` starts at the same frame as a forward window and samples every
//! agent's track at `r` frame steps apart instead of one: frame `j` of the window is the
//! recording at time `start + j·r·step`, linearly interpolated between the two recorded
//! frames around it (both must be recorded for that agent, one frame step apart). Read at the
//! dataset's time step, every speed is `r` times the recorded one and every acceleration
//! `r²` times, while the distances between agents at any instant stay as recorded. This
//! differs from `train.scale_augment`, which scales every length, the gaps between people
//! too.
//!
//! A paced window is a training example of its own, never an input of its forward window:
//! its targets are the agents it sees in all of its frames and its context agents those it
//! sees in some observed frame, as [`crate::window`] cuts them. It is only made from
//! training recordings.

use std::collections::{BTreeMap, HashMap};

use crate::error::DataError;
use crate::track::{Recording, Row};
use crate::window::{Window, WindowAgent, WindowConfig};

/// Pace levels of [`pace_rates`], the unit rate (the forward windows) included.
pub const PACE_LEVELS: usize = 7;

/// The rates of the pace levels other than 1: `max^e` for `e` in `−1, −2/3, −1/3, 1/3, 2/3,
/// 1` (with the unit rate, seven levels evenly spaced in log rate over `[1/max, max]`).
///
/// # Panics
/// If `max` is not a finite number above 1.
#[track_caller]
pub fn pace_rates(max: f64) -> Vec<f64> {
    assert!(
        max.is_finite() && max > 1.0,
        "pace_rates: the largest rate must be a finite number above 1 (got {max})"
    );
    let half = (PACE_LEVELS / 2) as i32;
    (-half..=half)
        .filter(|&e| e != 0)
        .map(|e| max.powf(f64::from(e) / f64::from(half)))
        .collect()
}

/// One recording's tracks, by agent, each sorted by frame.
struct Tracks<'a> {
    step: i64,
    by_agent: HashMap<i64, Vec<Row>>,
    /// The recording's rows, sorted by frame (the [`Recording`] order).
    rows: &'a [Row],
}

impl<'a> Tracks<'a> {
    fn of(recording: &'a Recording) -> Self {
        let mut by_agent: HashMap<i64, Vec<Row>> = HashMap::new();
        for r in &recording.rows {
            by_agent.entry(r.agent).or_default().push(*r);
        }
        Self {
            step: recording.frame_step().unwrap_or(1),
            by_agent,
            rows: &recording.rows,
        }
    }

    /// Agent `agent`'s position `steps` frame steps after frame `start` (between the two
    /// recorded frames around it, one step apart, or on one), `None` where it is not
    /// recorded there.
    fn at(&self, agent: i64, start: i64, steps: f64) -> Option<[f64; 2]> {
        let track = self.by_agent.get(&agent)?;
        let whole = steps.floor();
        let lo_frame = start + whole as i64 * self.step;
        let i = track.binary_search_by_key(&lo_frame, |r| r.frame).ok()?;
        let lo = track[i];
        let frac = steps - whole;
        if frac <= 1e-9 {
            return Some([lo.x, lo.y]);
        }
        let hi = track
            .get(i + 1)
            .filter(|r| r.frame == lo_frame + self.step)?;
        Some([lo.x + frac * (hi.x - lo.x), lo.y + frac * (hi.y - lo.y)])
    }

    /// The agents with a row in frames `first..=last`, ascending.
    fn agents_between(&self, first: i64, last: i64) -> Vec<i64> {
        let from = self.rows.partition_point(|r| r.frame < first);
        let to = self.rows.partition_point(|r| r.frame <= last);
        let mut ids: Vec<i64> = self.rows[from..to].iter().map(|r| r.agent).collect();
        ids.sort_unstable();
        ids.dedup();
        ids
    }
}

/// The window starting at frame `start` of `tracks` at `rate`, or `None` when fewer than
/// `config.min_targets` agents are seen in all of its frames.
fn paced_window(
    tracks: &Tracks<'_>,
    file: &str,
    start: i64,
    rate: f64,
    config: &WindowConfig,
) -> Option<Window> {
    let len = config.len();
    let offsets: Vec<f64> = (0..len).map(|j| j as f64 * rate).collect();
    let last = start + (offsets[len - 1].ceil() as i64 + 1) * tracks.step;
    let mut agents = Vec::new();
    for id in tracks.agents_between(start, last) {
        let positions: Vec<Option<[f64; 2]>> =
            offsets.iter().map(|&u| tracks.at(id, start, u)).collect();
        if positions[..config.obs].iter().all(Option::is_none) {
            continue; // not seen while observed: neither context nor target
        }
        let target = positions.iter().all(Option::is_some);
        agents.push(WindowAgent {
            id,
            positions,
            target,
        });
    }
    if agents.iter().filter(|a| a.target).count() < config.min_targets.max(1) {
        return None;
    }
    Some(Window {
        file: file.to_string(),
        frames: offsets
            .iter()
            .map(|u| start + (u * tracks.step as f64).round() as i64)
            .collect(),
        agents,
    })
}

/// For every forward window of `recordings` (the windows [`crate::window::windows`] cuts,
/// given as `forward`), the window from the same frame at `rate` frame steps a frame, or
/// `None` where it would have too few targets (a training draw then keeps the forward
/// window).
///
/// # Errors
/// [`DataError::Invalid`] if `rate` is not a positive finite number, or a forward window
/// names a file that is not among `recordings`.
pub fn paced_partners(
    forward: &[Window],
    recordings: &[Recording],
    config: &WindowConfig,
    rate: f64,
) -> Result<Vec<Option<Window>>, DataError> {
    if !(rate.is_finite() && rate > 0.0) {
        return Err(DataError::Invalid {
            message: format!("pace: the rate must be a positive number (got {rate})"),
        });
    }
    let mut tracks: BTreeMap<String, Tracks<'_>> = BTreeMap::new();
    for r in recordings {
        tracks.entry(r.name()).or_insert_with(|| Tracks::of(r));
    }
    forward
        .iter()
        .map(|w| {
            let t = tracks.get(&w.file).ok_or_else(|| DataError::Invalid {
                message: format!(
                    "pace: window from frame {} names {}, which is not a training recording",
                    w.start_frame(),
                    w.file
                ),
            })?;
            Ok(paced_window(t, &w.file, w.start_frame(), rate, config))
        })
        .collect()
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

    /// Agent 1 walks x = f² over frames 0..8 (step 10); agent 2 stands at (0, 5) over frames
    /// 0..3; agent 3 appears at frame 5.
    fn recording() -> Recording {
        let mut rows = Vec::new();
        for f in 0..8i64 {
            rows.push(Row {
                frame: f * 10,
                agent: 1,
                x: (f * f) as f64,
                y: 0.0,
            });
            if f <= 3 {
                rows.push(Row {
                    frame: f * 10,
                    agent: 2,
                    x: 0.0,
                    y: 5.0,
                });
            }
            if f >= 5 {
                rows.push(Row {
                    frame: f * 10,
                    agent: 3,
                    x: 1.0,
                    y: f as f64,
                });
            }
        }
        Recording {
            path: PathBuf::from("walk.txt"),
            rows,
        }
    }

    #[test]
    fn rates_are_log_even_around_one() {
        let r = pace_rates(1.6);
        assert_eq!(r.len(), PACE_LEVELS - 1);
        approx::assert_relative_eq!(r[0], 1.0 / 1.6, epsilon = 1e-12);
        approx::assert_relative_eq!(r[5], 1.6, epsilon = 1e-12);
        approx::assert_relative_eq!(r[2] * r[3], 1.0, epsilon = 1e-12);
        approx::assert_relative_eq!(r[3] * r[3] * r[3], 1.6, epsilon = 1e-12);
    }

    #[test]
    fn a_paced_window_samples_each_track_at_the_rate() {
        let rec = recording();
        let forward = windows(std::slice::from_ref(&rec), &config()).unwrap();
        // Twice as fast: frames 0, 20, 40, 60 of the window from frame 0.
        let fast = paced_partners(&forward, std::slice::from_ref(&rec), &config(), 2.0).unwrap();
        let w = fast[0].as_ref().unwrap();
        assert_eq!(w.frames, vec![0, 20, 40, 60]);
        let walk: Vec<[f64; 2]> = w.agents[0].positions.iter().map(|p| p.unwrap()).collect();
        assert_eq!(walk, vec![[0.0, 0.0], [4.0, 0.0], [16.0, 0.0], [36.0, 0.0]]);
        assert!(w.agents[0].target);
        // Agent 2 is seen while observed (frames 0 and 20), gone after frame 30: context.
        assert_eq!(w.agents[1].id, 2);
        assert!(!w.agents[1].target);
        assert_eq!(w.agents[1].positions[3], None);
        // Agent 3 first appears in the future: left out, as the forward cut does.
        assert_eq!(w.agents.len(), 2);
        // Half as fast: between recorded frames, linearly interpolated.
        let slow = paced_partners(&forward, std::slice::from_ref(&rec), &config(), 0.5).unwrap();
        let w = slow[1].as_ref().unwrap();
        assert_eq!(w.frames, vec![10, 15, 20, 25]);
        let xs: Vec<f64> = w.agents[0]
            .positions
            .iter()
            .map(|p| p.unwrap()[0])
            .collect();
        assert_eq!(xs, vec![1.0, 2.5, 4.0, 6.5]);
        // The windows pair with the forward ones, index for index.
        assert_eq!(slow.len(), forward.len());
        for (f, p) in forward.iter().zip(&slow) {
            assert_eq!(p.as_ref().unwrap().start_frame(), f.start_frame());
        }
    }

    #[test]
    fn a_span_past_the_recording_has_no_partner() {
        let rec = recording();
        let forward = windows(std::slice::from_ref(&rec), &config()).unwrap();
        // From frame 40 three steps of two frames reach frame 100, past the last (70).
        let fast = paced_partners(&forward, std::slice::from_ref(&rec), &config(), 2.0).unwrap();
        assert_eq!(forward[4].start_frame(), 40);
        assert!(fast[4].is_none());
        assert!(fast[2].is_none()); // frames 20..80
        assert!(fast[1].is_some()); // frames 10..70
    }

    #[test]
    fn an_interpolation_needs_both_frames() {
        // Agent 1 is missing at frame 30: half-pace samples at 25 and 35 read no position.
        let mut rec = recording();
        rec.rows.retain(|r| !(r.agent == 1 && r.frame == 30));
        let t = Tracks::of(&rec);
        assert_eq!(t.at(1, 20, 0.5), None);
        assert_eq!(t.at(1, 20, 1.5), None);
        assert_eq!(t.at(1, 20, 2.0), Some([16.0, 0.0]));
        assert_eq!(t.at(1, 40, 0.5), Some([20.5, 0.0]));
        assert_eq!(t.at(9, 0, 0.0), None);
        // Frame ids need not be multiples of the step: offsets count from the start.
        let mut shifted = recording();
        shifted.rows.iter_mut().for_each(|r| r.frame += 3);
        let t = Tracks::of(&shifted);
        assert_eq!(t.at(1, 13, 0.5), Some([2.5, 0.0]));
    }

    #[test]
    fn bad_rates_and_foreign_windows_are_refused() {
        let rec = recording();
        let forward = windows(std::slice::from_ref(&rec), &config()).unwrap();
        for rate in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e =
                paced_partners(&forward, std::slice::from_ref(&rec), &config(), rate).unwrap_err();
            assert!(e.to_string().contains("rate must be a positive"), "{e}");
        }
        let mut other = rec.clone();
        other.path = PathBuf::from("other.txt");
        let e = paced_partners(&forward, &[other], &config(), 2.0).unwrap_err();
        assert!(e.to_string().contains("names walk.txt"), "{e}");
    }
}
