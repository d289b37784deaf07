//! `rankformer predict`: every target agent of every window, all K modes with their
//! probabilities, in world coordinates, as CSV or JSON.

use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};
use rankformer::Decode;
use rankformer::predict::{WindowPrediction, most_probable, predict_windows};
use serde::Serialize;
use trajdata::window::Window;

use crate::data_args::part;
use trajdata::spec::DataSpec;

/// Options of `rankformer predict`.
#[derive(Args)]
pub struct PredictArgs {
    #[command(flatten)]
    data: DataSpec,
    #[command(flatten)]
    source: crate::model_data::ModelSource,
    /// Output file (written atomically).
    #[arg(long, required_unless_present = "stream")]
    out: Option<PathBuf>,
    /// Read observation rows (`frame,agent_id,x,y`; commas, tabs or spaces) on standard
    /// input as a tracker emits them, and after each completed frame write one JSON line of
    /// predictions for every agent with enough history (world coordinates, K modes,
    /// probabilities). A malformed row gets a message on standard error and is skipped.
    #[arg(long, conflicts_with_all = ["out", "format"])]
    stream: bool,
    /// With `--stream`: frame numbers between two consecutive model frames (10 for ETH/UCY's
    /// numbering). Default: the smallest gap between two frames seen.
    #[arg(long, requires = "stream")]
    frame_step: Option<i64>,
    /// Output format (default: from the file's extension, else csv).
    #[arg(long, value_enum)]
    format: Option<PredictFormat>,
}

/// Output format of `predict`.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub enum PredictFormat {
    /// One row per window, agent, mode and step:
    /// `file,start_frame,agent_id,mode,prob,step,x,y`.
    Csv,
    /// The same content nested by window, agent and mode.
    Json,
}

/// The header of the CSV format.
pub const CSV_HEADER: [&str; 8] = [
    "file",
    "start_frame",
    "agent_id",
    "mode",
    "prob",
    "step",
    "x",
    "y",
];

/// A predictions file in JSON.
#[derive(Serialize)]
struct PredictionsJson {
    checkpoint: String,
    split: String,
    part: String,
    protocol: String,
    k: usize,
    pred: usize,
    units: &'static str,
    windows: Vec<WindowJson>,
}

#[derive(Serialize)]
struct WindowJson {
    file: String,
    start_frame: i64,
    agents: Vec<AgentJson>,
}

#[derive(Serialize)]
struct AgentJson {
    agent_id: i64,
    /// The most probable mode (what top-1 metrics score).
    top1: usize,
    modes: Vec<ModeJson>,
}

#[derive(Serialize)]
struct ModeJson {
    mode: usize,
    prob: f64,
    /// World positions at steps 1..T_pred.
    points: Vec<[f64; 2]>,
}

/// One target agent's prediction in world coordinates.
struct WorldAgent {
    id: i64,
    probs: Vec<f64>,
    modes: Vec<Vec<[f64; 2]>>,
}

/// The target agents of one window, moved from their local frames to world coordinates.
fn world_targets(p: &WindowPrediction) -> Vec<WorldAgent> {
    (0..p.agents.len())
        .filter(|&a| p.target[a])
        .map(|a| WorldAgent {
            id: p.ids[a],
            probs: p.agents[a].probs.clone(),
            modes: p.world_modes(a),
        })
        .collect()
}

fn csv_bytes(windows: &[Window], preds: &[WindowPrediction]) -> Result<Vec<u8>, String> {
    let mut w = csv::Writer::from_writer(Vec::new());
    let err = |e: csv::Error| e.to_string();
    w.write_record(CSV_HEADER).map_err(err)?;
    for (win, p) in windows.iter().zip(preds) {
        let (file, start) = (win.file.as_str(), win.start_frame().to_string());
        for agent in world_targets(p) {
            let id = agent.id.to_string();
            for (k, mode) in agent.modes.iter().enumerate() {
                let (k_s, prob) = (k.to_string(), format!("{:.6e}", agent.probs[k]));
                for (step, q) in mode.iter().enumerate() {
                    let (step, x, y) = ((step + 1).to_string(), q[0].to_string(), q[1].to_string());
                    w.write_record([file, &start, &id, &k_s, &prob, &step, &x, &y])
                        .map_err(err)?;
                }
            }
        }
    }
    w.into_inner().map_err(|e| e.to_string())
}

/// Runs `rankformer predict`.
pub fn run(args: &PredictArgs) -> Result<(), String> {
    if args.stream {
        return crate::stream::run(&args.source.checkpoint_path()?, args.frame_step);
    }
    let out = args
        .out
        .as_ref()
        .expect("clap requires --out without --stream");
    let m = args.source.load(&args.data)?;
    let which = part(args.source.part);
    let windows = m.data.windows(which)?;
    if windows.is_empty() {
        return Err(format!(
            "{} / {}: no window to predict",
            m.data.label(),
            which.dir()
        ));
    }
    m.check_memory(&windows)?;
    let preds = predict_windows(
        &m.loaded.model,
        &m.loaded.store,
        &windows,
        &m.scene,
        m.loaded.config.train.eval_batch_scenes,
        Decode::Targets,
    );
    let format = args.format.unwrap_or_else(|| format_of(out));
    let bytes = match format {
        PredictFormat::Csv => csv_bytes(&windows, &preds)?,
        PredictFormat::Json => {
            let cfg = &m.loaded.config.model;
            let json = PredictionsJson {
                checkpoint: m.checkpoint.display().to_string(),
                split: m.data.label(),
                part: which.dir().to_string(),
                protocol: m.windows.protocol.name().to_string(),
                k: cfg.k,
                pred: cfg.pred,
                units: "the dataset's, after --scale / --pixel-scale (metres for ETH/UCY)",
                windows: windows
                    .iter()
                    .zip(&preds)
                    .map(|(w, p)| WindowJson {
                        file: w.file.clone(),
                        start_frame: w.start_frame(),
                        agents: world_targets(p)
                            .into_iter()
                            .map(|a| AgentJson {
                                agent_id: a.id,
                                top1: most_probable(&a.probs),
                                modes: a
                                    .modes
                                    .into_iter()
                                    .zip(&a.probs)
                                    .enumerate()
                                    .map(|(mode, (points, &prob))| ModeJson { mode, prob, points })
                                    .collect(),
                            })
                            .collect(),
                    })
                    .collect(),
            };
            serde_json::to_vec_pretty(&json).map_err(|e| e.to_string())?
        }
    };
    nn::fs::atomic_write(out, &bytes).map_err(|e| format!("{}: {e}", out.display()))?;
    let targets: usize = preds
        .iter()
        .map(|p| p.target.iter().filter(|&&t| t).count())
        .sum();
    eprintln!(
        "{} / {}: {} windows, {} target agents × {} modes → {}",
        m.data.label(),
        which.dir(),
        windows.len(),
        targets,
        m.loaded.config.model.k,
        out.display()
    );
    Ok(())
}

fn format_of(path: &Path) -> PredictFormat {
    match path.extension().and_then(|e| e.to_str()) {
        Some(e) if e.eq_ignore_ascii_case("json") => PredictFormat::Json,
        _ => PredictFormat::Csv,
    }
}
