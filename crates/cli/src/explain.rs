//! `rankformer explain`: the impact of agent j on agent i in a spatial attention layer,
//! `I_ij = ||α_ij · v_j||` summed over heads, drawn on the scene as red arrows (the paper's
//! interpretation figure), with the links as CSV.

use std::path::PathBuf;

use clap::Args;
use rankformer::SpatialLayer;
use rankformer::explain::{Explanation, explain_window};
use trajdata::window::Window;

use crate::data_args::part;
use crate::figures::scene::{AgentDrawing, Arrow, SceneDrawing, scenes_svg};
use trajdata::spec::DataSpec;

/// Options of `rankformer explain`.
#[derive(Args)]
pub struct ExplainArgs {
    #[command(flatten)]
    data: DataSpec,
    #[command(flatten)]
    source: crate::model_data::ModelSource,
    /// The window: its index in the part (as `predict` orders them) or `file:start_frame`.
    #[arg(long)]
    window: String,
    /// The spatial attention layer: `ranker` (the paper's figure) or `encoder:<l>`.
    #[arg(long, default_value = "ranker")]
    layer: String,
    /// Links with a normalised impact below this are dropped.
    #[arg(long, default_value_t = 0.05, allow_negative_numbers = true)]
    threshold: f64,
    /// Observed frame (0-based) whose arrows are drawn (default: the last observed one).
    #[arg(long)]
    frame: Option<usize>,
    /// Draw only the arrows into this agent (its id in the file): who drives it.
    #[arg(long)]
    focus: Option<i64>,
    /// The figure (standalone SVG; written atomically).
    #[arg(long)]
    out: PathBuf,
    /// Also write every link of every observed frame here: `i,j,frame,impact` (agent ids,
    /// the dataset's frame id).
    #[arg(long)]
    impacts: Option<PathBuf>,
}

/// Parses `ranker` or `encoder:<l>`.
fn parse_layer(s: &str) -> Result<SpatialLayer, String> {
    match s.split_once(':') {
        None if s == "ranker" => Ok(SpatialLayer::Ranker),
        Some(("encoder", l)) => l
            .parse()
            .map(SpatialLayer::Encoder)
            .map_err(|_| format!("--layer {s}: `{l}` is not a layer number")),
        _ => Err(format!("--layer {s}: use `ranker` or `encoder:<l>`")),
    }
}

/// Finds the window `spec` names: an index, or `file:start_frame`.
fn find_window(windows: &[Window], spec: &str) -> Result<usize, String> {
    if let Ok(i) = spec.parse::<usize>() {
        return if i < windows.len() {
            Ok(i)
        } else {
            Err(format!(
                "--window {i}: the part has {} windows (0..{})",
                windows.len(),
                windows.len().saturating_sub(1)
            ))
        };
    }
    let (file, start) = spec
        .rsplit_once(':')
        .ok_or_else(|| format!("--window {spec}: use an index or file:start_frame"))?;
    let start: i64 = start
        .parse()
        .map_err(|_| format!("--window {spec}: `{start}` is not a frame id"))?;
    windows
        .iter()
        .position(|w| w.file == file && w.start_frame() == start)
        .ok_or_else(|| format!("--window {spec}: no window of {file} starts at frame {start}"))
}

/// The figure's content: everything in world coordinates minus the mean current position.
fn drawing(ex: &Explanation, frame: usize, focus: Option<usize>, title: String) -> SceneDrawing {
    let present: Vec<[f64; 2]> = ex.history.iter().filter_map(|h| h[frame]).collect();
    let centre = if present.is_empty() {
        [0.0, 0.0]
    } else {
        let n = present.len() as f64;
        [
            present.iter().map(|p| p[0]).sum::<f64>() / n,
            present.iter().map(|p| p[1]).sum::<f64>() / n,
        ]
    };
    let local = |p: [f64; 2]| [p[0] - centre[0], p[1] - centre[1]];
    let agents = (0..ex.ids.len())
        .map(|a| AgentDrawing {
            history: ex.history[a].iter().flatten().map(|&p| local(p)).collect(),
            future: ex.future[a].iter().flatten().map(|&p| local(p)).collect(),
            current: ex.history[a][ex.obs - 1].map(local),
            modes: ex.modes[a]
                .0
                .iter()
                .zip(&ex.modes[a].1)
                .map(|(m, &p)| (m.iter().map(|&q| local(q)).collect(), p))
                .collect(),
        })
        .collect();
    let arrows = ex
        .impacts
        .iter()
        .filter(|l| l.frame == frame && focus.is_none_or(|f| l.i == f))
        .filter_map(|l| {
            Some(Arrow {
                from: local(ex.history[l.i][frame]?),
                to: local(ex.history[l.j][frame]?),
                weight: l.impact,
            })
        })
        .collect();
    SceneDrawing {
        title,
        agents,
        arrows,
    }
}

/// Runs `rankformer explain`.
pub fn run(args: &ExplainArgs) -> Result<(), String> {
    let layer = parse_layer(&args.layer)?;
    if !(args.threshold.is_finite() && args.threshold >= 0.0) {
        return Err(format!(
            "--threshold {}: must be a non-negative number",
            args.threshold
        ));
    }
    let m = args.source.load(&args.data)?;
    let ckpt = m.checkpoint.clone();
    let cfg = &m.loaded.config.model;
    if let SpatialLayer::Encoder(l) = layer
        && l >= cfg.enc_layers
    {
        return Err(format!(
            "--layer encoder:{l}: the model has {} encoder layers (0..{})",
            cfg.enc_layers,
            cfg.enc_layers.saturating_sub(1)
        ));
    }
    let frame = args.frame.unwrap_or(cfg.obs - 1);
    if frame >= cfg.obs {
        return Err(format!(
            "--frame {frame}: the model observes frames 0..{}",
            cfg.obs - 1
        ));
    }
    let which = part(args.source.part);
    let windows = m.data.windows(which)?;
    let w = &windows[find_window(&windows, &args.window)?];
    let ex = explain_window(
        &m.loaded.model,
        &m.loaded.store,
        w,
        &m.scene,
        layer,
        args.threshold,
    )
    .ok_or_else(|| {
        format!(
            "{}: the model has no spatial attention (trained with --no-spatial): no impact to show",
            ckpt.display()
        )
    })?;
    let title = format!(
        "{} from frame {} ({} layer, observed frame {}, links ≥ {})",
        w.file,
        w.start_frame(),
        args.layer,
        frame,
        args.threshold
    );
    let focus = match args.focus {
        None => None,
        Some(id) => Some(ex.ids.iter().position(|&i| i == id).ok_or_else(|| {
            format!(
                "--focus {id}: no such agent in this window (agents: {:?})",
                ex.ids
            )
        })?),
    };
    let scene = drawing(&ex, frame, focus, title);
    let arrows = scene.arrows.len();
    let height = scene.fitting_height(1000);
    let svg = scenes_svg(&[scene], 1, 1000, height)?;
    nn::fs::atomic_write(&args.out, svg.as_bytes())
        .map_err(|e| format!("{}: {e}", args.out.display()))?;
    if let Some(path) = &args.impacts {
        let mut text = String::from("i,j,frame,impact\n");
        for l in &ex.impacts {
            text.push_str(&format!(
                "{},{},{},{:.6}\n",
                ex.ids[l.i], ex.ids[l.j], w.frames[l.frame], l.impact
            ));
        }
        nn::fs::atomic_write(path, text.as_bytes())
            .map_err(|e| format!("{}: {e}", path.display()))?;
    }
    eprintln!(
        "{} from frame {}: {} agents, {arrows} arrows at observed frame {frame} → {}",
        w.file,
        w.start_frame(),
        ex.ids.len(),
        args.out.display()
    );
    Ok(())
}
