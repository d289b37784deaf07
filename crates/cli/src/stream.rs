//! `rankformer predict --stream`: observation rows (`frame,agent_id,x,y`, CSV, TSV or
//! spaces) on standard input, as a tracker emits them; after each completed frame one JSON
//! line on standard output with the predictions of every agent that has enough history.
//! Memory stays bounded: only the model's observation window is kept.

use std::collections::{BTreeSet, VecDeque};
use std::io::{BufRead, Write};
use std::path::Path;

use rankformer::predictor::{Forecasts, Observation, PredictError, Predictor};
use serde::Serialize;

/// One output line.
#[derive(Serialize)]
struct FrameJson {
    /// The last observed frame: the futures start one frame step after it.
    after_frame: i64,
    agents: Vec<AgentJson>,
    /// Agents seen at this frame with one observed frame so far (not predicted yet).
    too_short: Vec<i64>,
}

#[derive(Serialize)]
struct AgentJson {
    agent_id: i64,
    /// The most probable mode.
    top1: usize,
    probs: Vec<f64>,
    /// `K` modes of `T_pred` world positions.
    modes: Vec<Vec<[f64; 2]>>,
}

/// A row, `None` for a blank line.
fn parse_row(line: &str) -> Result<Option<Observation>, String> {
    let fields: Vec<&str> = line
        .split(|c: char| c == ',' || c == ';' || c.is_whitespace())
        .filter(|f| !f.is_empty())
        .collect();
    if fields.is_empty() {
        return Ok(None);
    }
    let [frame, agent, x, y] = fields[..] else {
        return Err(format!(
            "{} fields, expected 4 (frame, agent_id, x, y)",
            fields.len()
        ));
    };
    use trajdata::eth_ucy::{coordinate_in_range, parse_coord, parse_id};
    let coord = |f: &str, what: &str| -> Result<f64, String> {
        let v = parse_coord(f, what)?;
        if !coordinate_in_range(v) {
            return Err(format!(
                "{what} `{f}` is not a finite coordinate within ±1e9"
            ));
        }
        Ok(v)
    };
    Ok(Some(Observation {
        frame: parse_id(frame, "frame")?,
        agent: parse_id(agent, "agent_id")?,
        x: coord(x, "x")?,
        y: coord(y, "y")?,
    }))
}

/// The window of rows the next prediction reads, and what is known of the frame step.
struct Buffer {
    rows: VecDeque<Observation>,
    /// Agents already seen in the frame being collected.
    in_frame: BTreeSet<i64>,
    /// The frame step: given, or the smallest gap between two completed frames.
    step: Option<i64>,
    previous_frame: Option<i64>,
    obs: usize,
}

impl Buffer {
    /// Drops rows older than the observation window ending at `frame`.
    fn prune(&mut self, frame: i64) {
        let Some(step) = self.step else { return };
        let first = frame.saturating_sub(step.saturating_mul(self.obs as i64 - 1));
        while self.rows.front().is_some_and(|o| o.frame < first) {
            self.rows.pop_front();
        }
    }
}

fn json_line(frame: i64, f: Forecasts) -> FrameJson {
    FrameJson {
        after_frame: frame,
        agents: f
            .agents
            .into_iter()
            .map(|a| AgentJson {
                agent_id: a.agent,
                top1: a.top(),
                probs: a.probs,
                modes: a.modes,
            })
            .collect(),
        too_short: f.too_short,
    }
}

/// Runs the stream over standard input until its end.
///
/// # Errors
/// An unloadable checkpoint, or standard input or output failing.
pub fn run(checkpoint: &Path, frame_step: Option<i64>) -> Result<(), String> {
    let mut predictor = Predictor::load(checkpoint).map_err(|e| e.to_string())?;
    if let Some(s) = frame_step {
        if s <= 0 {
            return Err(format!("--frame-step {s}: must be positive"));
        }
        predictor = predictor.with_frame_step(s);
    }
    let stdin = std::io::stdin();
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut buf = Buffer {
        rows: VecDeque::new(),
        in_frame: BTreeSet::new(),
        step: frame_step,
        previous_frame: None,
        obs: predictor.observed_frames(),
    };
    let mut current: Option<i64> = None;
    let emit = |buf: &mut Buffer, frame: i64, out: &mut dyn Write| -> Result<(), String> {
        if let Some(prev) = buf.previous_frame
            && frame_step.is_none()
        {
            buf.step = Some(buf.step.map_or(frame - prev, |s| s.min(frame - prev)));
        }
        buf.previous_frame = Some(frame);
        buf.prune(frame);
        let rows: Vec<Observation> = buf.rows.iter().copied().collect();
        let forecasts = match predictor.predict(&rows) {
            Ok(f) => f,
            // The stream's first frame: every agent seen once, none predicted yet.
            Err(PredictError::OneFrame) => Forecasts {
                agents: Vec::new(),
                too_short: buf.in_frame.iter().copied().collect(),
            },
            Err(e) => {
                eprintln!("frame {frame}: no prediction: {e}");
                return Ok(());
            }
        };
        let line =
            serde_json::to_string(&json_line(frame, forecasts)).map_err(|e| e.to_string())?;
        writeln!(out, "{line}")
            .and_then(|()| out.flush())
            .map_err(|e| format!("standard output: {e}"))
    };
    for (n, line) in stdin.lock().lines().enumerate() {
        let line = line.map_err(|e| format!("standard input, line {}: {e}", n + 1))?;
        let o = match parse_row(&line) {
            Ok(Some(o)) => o,
            Ok(None) => continue,
            // A header line (no numbers in it) is not an error.
            Err(_) if n == 0 && !line.chars().any(|c| c.is_ascii_digit()) => continue,
            Err(e) => {
                eprintln!("standard input, line {}: {e}; skipped", n + 1);
                continue;
            }
        };
        match current {
            Some(c) if o.frame < c => {
                eprintln!(
                    "standard input, line {}: frame {} comes after frame {c}; skipped",
                    n + 1,
                    o.frame
                );
                continue;
            }
            Some(c) if o.frame > c => {
                emit(&mut buf, c, &mut out)?;
                buf.in_frame.clear();
            }
            _ => {}
        }
        if !buf.in_frame.insert(o.agent) {
            eprintln!(
                "standard input, line {}: agent {} appears twice in frame {}; skipped",
                n + 1,
                o.agent,
                o.frame
            );
            continue;
        }
        current = Some(o.frame);
        buf.rows.push_back(o);
    }
    if let Some(c) = current {
        emit(&mut buf, c, &mut out)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_parse_in_every_layout_and_bad_ones_say_why() {
        let o = parse_row("10,3,1.5,-2").unwrap().unwrap();
        assert_eq!((o.frame, o.agent, o.x, o.y), (10, 3, 1.5, -2.0));
        assert_eq!(parse_row("10.0\t3.0\t1.5\t-2").unwrap(), Some(o));
        assert_eq!(parse_row("  ").unwrap(), None);
        assert!(parse_row("10,3,1.5").unwrap_err().contains("3 fields"));
        assert!(
            parse_row("10,3,nan,1")
                .unwrap_err()
                .contains("x `nan` is NaN")
        );
        assert!(
            parse_row("10.5,3,1,1")
                .unwrap_err()
                .contains("frame `10.5`")
        );
        assert!(
            parse_row("1e300,3,1,1")
                .unwrap_err()
                .contains("frame `1e300` is beyond ±2^53")
        );
        assert!(
            parse_row("1,3,1e10,1")
                .unwrap_err()
                .contains("x `1e10` is not a finite coordinate within ±1e9")
        );
    }
}
