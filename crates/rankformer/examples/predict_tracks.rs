//! Predicts from a file of observed tracks with a shipped model or a trained checkpoint,
//! through the library entry point [`rankformer::predictor::Predictor`]:
//!
//! ```text
//! cargo run --release -p rankformer --example predict_tracks -- zara1 tracks.txt
//! cargo run --release -p rankformer --example predict_tracks -- \
//!     runs/zara1/best.safetensors tracks.txt
//! ```
//!
//! `tracks.txt` holds `frame agent_id x y` rows (tabs, spaces or commas; ETH/UCY's layout).
//! Every agent seen at the latest frame with two or more observed frames gets its most
//! probable future, printed as one line per agent.

use std::path::Path;
use std::process::ExitCode;

use rankformer::predictor::{Observation, Predictor};
use trajdata::eth_ucy::{parse_coord, parse_id};

fn parse(path: &Path) -> Result<Vec<Observation>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|f| !f.is_empty())
            .collect();
        if fields.is_empty() {
            continue;
        }
        let at = |m: String| format!("{}:{}: {m}", path.display(), i + 1);
        let [frame, agent, x, y] = fields[..] else {
            return Err(at("expected `frame agent_id x y`".into()));
        };
        rows.push(Observation {
            frame: parse_id(frame, "frame").map_err(at)?,
            agent: parse_id(agent, "agent_id").map_err(at)?,
            x: parse_coord(x, "x").map_err(at)?,
            y: parse_coord(y, "y").map_err(at)?,
        });
    }
    Ok(rows)
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [model, tracks] = &args[..] else {
        return Err(
            "usage: predict_tracks <shipped model name | checkpoint.safetensors> <tracks.txt>"
                .into(),
        );
    };
    let path = rankformer::shipped::resolve(model).map_err(|e| e.to_string())?;
    let predictor = Predictor::load(&path).map_err(|e| e.to_string())?;
    let out = predictor
        .predict(&parse(Path::new(tracks))?)
        .map_err(|e| format!("{tracks}: {e}"))?;
    for f in &out.agents {
        let k = f.top();
        let end = f.modes[k].last().copied().unwrap_or_default();
        println!(
            "agent {} after frame {}: most probable of {} modes (p = {:.2}) ends at ({:.2}, {:.2})",
            f.agent,
            f.after_frame,
            f.modes.len(),
            f.probs[k],
            end[0],
            end[1]
        );
    }
    if !out.too_short.is_empty() {
        println!(
            "not predicted (one observed frame so far): {:?}",
            out.too_short
        );
    }
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
