//! `rankformer plot`: a run's training curves (`--run`), or a grid of scenes with their
//! predicted modes from a `rankformer predict` file (`--predictions`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use clap::Args;

use crate::data_args::{PartArg, part};
use crate::figures::curves::{curves_svg, read_metrics};
use crate::figures::scene::{AgentDrawing, SceneDrawing, scenes_svg};
use trajdata::spec::DataSpec;

/// Options of `rankformer plot`.
#[derive(Args)]
pub struct PlotArgs {
    /// A run directory: plot its `metrics.csv` (losses, validation ADE/FDE per epoch).
    #[arg(
        long,
        conflicts_with = "predictions",
        required_unless_present = "predictions"
    )]
    run: Option<PathBuf>,
    /// A predictions file (CSV or JSON from `rankformer predict`): a grid of scenes.
    #[arg(long)]
    predictions: Option<PathBuf>,
    /// With --predictions: the data the predictions were made on, to draw history and truth
    /// too (the same flags `predict` took).
    #[command(flatten)]
    data: DataSpec,
    /// With --predictions and data flags: the part predicted.
    #[arg(long, value_enum, default_value_t = PartArg::Test)]
    part: PartArg,
    /// With --predictions: how many windows (evenly spaced through the file).
    #[arg(long, default_value_t = 9)]
    windows: usize,
    /// With --predictions: scenes per row.
    #[arg(long, default_value_t = 3)]
    cols: usize,
    /// The figure (standalone SVG; written atomically).
    #[arg(long)]
    out: PathBuf,
}

/// Per agent id, its modes `(probability, points)`.
type WindowModes = BTreeMap<i64, Vec<(f64, Vec<[f64; 2]>)>>;

/// Per window `(file, start_frame)`, its agents' modes.
type Predictions = BTreeMap<(String, i64), WindowModes>;

fn read_predictions(path: &Path) -> Result<Predictions, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut out = Predictions::new();
    let bad = |line: usize, what: &str| format!("{}:{line}: {what}", path.display());
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"))
    {
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let windows = v["windows"]
            .as_array()
            .ok_or_else(|| format!("{}: no `windows` list", path.display()))?;
        let field = |at: String, what: &str| format!("{}: {at}: no {what}", path.display());
        for (wi, w) in windows.iter().enumerate() {
            let at = format!("windows[{wi}]");
            let key = (
                w["file"]
                    .as_str()
                    .ok_or_else(|| field(at.clone(), "`file` string"))?
                    .to_string(),
                w["start_frame"]
                    .as_i64()
                    .ok_or_else(|| field(at.clone(), "integer `start_frame`"))?,
            );
            let agents = out.entry(key).or_default();
            let list = w["agents"]
                .as_array()
                .ok_or_else(|| field(at.clone(), "`agents` list"))?;
            for (ai, a) in list.iter().enumerate() {
                let at = format!("{at}.agents[{ai}]");
                let id = a["agent_id"]
                    .as_i64()
                    .ok_or_else(|| field(at.clone(), "integer `agent_id`"))?;
                let mut modes = Vec::new();
                let list = a["modes"]
                    .as_array()
                    .ok_or_else(|| field(at.clone(), "`modes` list"))?;
                for (mi, m) in list.iter().enumerate() {
                    let at = format!("{at}.modes[{mi}]");
                    let prob = m["prob"]
                        .as_f64()
                        .ok_or_else(|| field(at.clone(), "number `prob`"))?;
                    let points = m["points"]
                        .as_array()
                        .ok_or_else(|| field(at.clone(), "`points` list"))?
                        .iter()
                        .map(|p| match (p[0].as_f64(), p[1].as_f64()) {
                            (Some(x), Some(y)) => Ok([x, y]),
                            _ => Err(field(at.clone(), "[x, y] numbers in every point")),
                        })
                        .collect::<Result<Vec<_>, _>>()?;
                    modes.push((prob, points));
                }
                agents.insert(id, modes);
            }
        }
        check_predictions(path, &out)?;
        return Ok(out);
    }
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let header = reader
        .headers()
        .map_err(|e| bad(1, &e.to_string()))?
        .clone();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| format!("{}: no `{name}` column", path.display()))
    };
    let cols = crate::predict::CSV_HEADER.map(col);
    let [file, start, agent, mode, prob, _, x, y] = match cols {
        [Ok(a), Ok(b), Ok(c), Ok(d), Ok(e), Ok(f), Ok(g), Ok(h)] => [a, b, c, d, e, f, g, h],
        other => return Err(other.into_iter().find_map(Result::err).unwrap_or_default()),
    };
    for (i, record) in reader.records().enumerate() {
        let line = i + 2;
        let r = record.map_err(|e| bad(line, &e.to_string()))?;
        let num = |c: usize| -> Result<f64, String> {
            r[c].parse()
                .map_err(|_| bad(line, &format!("`{}` is not a number", &r[c])))
        };
        let int = |c: usize| -> Result<i64, String> {
            r[c].parse()
                .map_err(|_| bad(line, &format!("`{}` is not an integer", &r[c])))
        };
        let modes = out
            .entry((r[file].to_string(), int(start)?))
            .or_default()
            .entry(int(agent)?)
            .or_default();
        let k = usize::try_from(int(mode)?)
            .ok()
            .filter(|&k| k < rankformer::MAX_MODES)
            .ok_or_else(|| {
                bad(
                    line,
                    &format!(
                        "mode `{}` is not a mode index (0 to {})",
                        &r[mode],
                        rankformer::MAX_MODES - 1
                    ),
                )
            })?;
        if modes.len() <= k {
            modes.resize(k + 1, (0.0, Vec::new()));
        }
        modes[k].0 = num(prob)?;
        modes[k].1.push([num(x)?, num(y)?]);
    }
    check_predictions(path, &out)?;
    Ok(out)
}

/// Every point finite and within the readers' coordinate range, every probability in
/// `[0, 1]`: a prediction file that is not gives an error naming the agent, not a figure
/// drawn from NaN.
fn check_predictions(path: &Path, out: &Predictions) -> Result<(), String> {
    let limit = trajdata::eth_ucy::MAX_COORDINATE;
    for ((file, start), agents) in out {
        for (agent, modes) in agents {
            for (k, (prob, points)) in modes.iter().enumerate() {
                let at = || {
                    format!(
                        "{}: {file}@{start}, agent {agent}, mode {k}",
                        path.display()
                    )
                };
                if !(0.0..=1.0).contains(prob) {
                    return Err(format!("{}: probability {prob} is not in [0, 1]", at()));
                }
                if let Some(p) = points
                    .iter()
                    .find(|p| !p.iter().all(|&v| trajdata::eth_ucy::coordinate_in_range(v)))
                {
                    return Err(format!(
                        "{}: point ({}, {}) is not a finite coordinate within ±{limit:e}",
                        at(),
                        p[0],
                        p[1]
                    ));
                }
            }
        }
    }
    Ok(())
}

/// Runs `rankformer plot`.
pub fn run(args: &PlotArgs) -> Result<(), String> {
    let svg = if let Some(run) = &args.run {
        let rows = read_metrics(&run.join("metrics.csv"))?;
        curves_svg(&rows, &format!("{} — {} epochs", run.display(), rows.len()))?
    } else {
        let path = args
            .predictions
            .as_ref()
            .expect("clap requires one of the two");
        let preds = read_predictions(path)?;
        if preds.is_empty() {
            return Err(format!("{}: no prediction in the file", path.display()));
        }
        let (windows, obs) = if args.data.is_unset() {
            (Vec::new(), 0)
        } else {
            (args.data.windows(part(args.part))?, args.data.config()?.obs)
        };
        let n = args.windows.clamp(1, preds.len());
        let keys: Vec<&(String, i64)> = preds.keys().collect();
        let scenes: Vec<SceneDrawing> = (0..n)
            .map(|i| {
                let key = keys[i * keys.len() / n];
                let window = windows
                    .iter()
                    .find(|w| w.file == key.0 && w.start_frame() == key.1);
                scene_of(key, &preds[key], window, obs)
            })
            .collect();
        scenes_svg(&scenes, args.cols, 420, 420)?
    };
    nn::fs::atomic_write(&args.out, svg.as_bytes())
        .map_err(|e| format!("{}: {e}", args.out.display()))?;
    eprintln!("→ {}", args.out.display());
    Ok(())
}

/// One window's scene: the predicted agents' modes, with history and truth of every agent
/// when the window's data is at hand.
fn scene_of(
    key: &(String, i64),
    agents: &WindowModes,
    window: Option<&trajdata::window::Window>,
    obs: usize,
) -> SceneDrawing {
    let mut drawn: Vec<AgentDrawing> = Vec::new();
    if let Some(w) = window {
        for a in &w.agents {
            drawn.push(AgentDrawing {
                history: a.positions[..obs].iter().flatten().copied().collect(),
                future: a.positions[obs..].iter().flatten().copied().collect(),
                current: a.positions[obs - 1],
                modes: agents.get(&a.id).map(|m| flip(m)).unwrap_or_default(),
            });
        }
    } else {
        drawn.extend(agents.values().map(|modes| AgentDrawing {
            modes: flip(modes),
            ..AgentDrawing::default()
        }));
    }
    SceneDrawing {
        title: format!("{} from frame {}", key.0, key.1),
        agents: drawn,
        arrows: Vec::new(),
    }
}

/// `(probability, points)` pairs as the figure takes them, `(points, probability)`.
fn flip(modes: &[(f64, Vec<[f64; 2]>)]) -> Vec<(Vec<[f64; 2]>, f64)> {
    modes.iter().map(|(p, pts)| (pts.clone(), *p)).collect()
}
