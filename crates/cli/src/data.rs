//! `rankformer data ...`: statistics of a dataset's parts, and export of any dataset (the
//! simulator's included) as plain ETH/UCY-style text files.

use clap::{Args, Subcommand, ValueEnum};
use serde::Serialize;
use trajdata::eth_ucy::Part;
use trajdata::speeds::{LastSpeeds, SpeedSummary};
use trajdata::stats::part_stats_of_windows;
use trajdata::window::windows_of;

use crate::data_args::{PartArg, part};
use trajdata::spec::DataSpec;

/// Output format.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum Format {
    /// Aligned text for people.
    Table,
    /// One JSON record.
    Json,
}

/// Where the data is and how to cut it. Serialised into a run's config so `--resume` and
#[derive(Args)]
pub struct DataCommand {
    #[command(subcommand)]
    command: DataSub,
}

#[derive(Subcommand)]
enum DataSub {
    /// Files, rows, agents, frame step and gaps, windows and target agents per part, and the
    /// targets' speeds at the last observed frame beside the training part's.
    Stats(StatsArgs),
    /// Write a dataset's parts (the simulator's included) as ETH/UCY-style text files,
    /// `<out>/<part>/<file>`, one `frame<TAB>agent<TAB>x<TAB>y` line per observation, in the
    /// units the readers produced (after `--scale` / `--pixel-scale`).
    Export(ExportArgs),
}

#[derive(Args)]
struct ExportArgs {
    #[command(flatten)]
    data: DataSpec,
    /// One part only (default: every part the dataset has).
    #[arg(long, value_enum)]
    part: Option<PartArg>,
    /// Output folder (created; files in it are replaced atomically).
    #[arg(long)]
    out: std::path::PathBuf,
}

#[derive(Args)]
struct StatsArgs {
    #[command(flatten)]
    data: DataSpec,
    /// One part only (default: train, val and test).
    #[arg(long, value_enum)]
    part: Option<PartArg>,
    /// Output format (JSON with one part is a single record with `windows` and `targets`).
    #[arg(long, value_enum, default_value_t = Format::Table)]
    format: Format,
}

/// Runs `rankformer data ...`.
pub fn run(cmd: &DataCommand) -> Result<(), String> {
    match &cmd.command {
        DataSub::Stats(args) => stats(args),
        DataSub::Export(args) => export(args),
    }
}

fn export(args: &ExportArgs) -> Result<(), String> {
    let parts: Vec<Part> = match args.part {
        Some(p) => vec![part(p)],
        None => args.data.parts(),
    };
    for p in parts {
        let dir = args.out.join(p.dir());
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        for recording in args.data.load(p)? {
            let mut text = String::with_capacity(recording.rows.len() * 32);
            for r in &recording.rows {
                text.push_str(&format!("{}\t{}\t{}\t{}\n", r.frame, r.agent, r.x, r.y));
            }
            let path = dir.join(recording.name());
            nn::fs::atomic_write(&path, text.as_bytes())
                .map_err(|e| format!("{}: {e}", path.display()))?;
            eprintln!("{}: {} rows", path.display(), recording.rows.len());
        }
    }
    Ok(())
}

#[derive(Serialize)]
struct PartRecord {
    split: String,
    part: Part,
    #[serde(flatten)]
    stats: trajdata::stats::PartStats,
    /// The targets' speeds at the last observed frame (units per second); `None` with no target.
    last_speed: Option<SpeedSummary>,
    /// The share of this part's targets faster than the training part's 99th percentile, when
    /// the training part is reported too and this is another part.
    above_train_p99: Option<f64>,
}

fn stats(args: &StatsArgs) -> Result<(), String> {
    let config = args.data.config()?;
    let parts: Vec<Part> = match args.part {
        Some(p) => vec![part(p)],
        None => args.data.parts(),
    };
    let dt = args.data.scene_config()?.dt;
    let mut records = Vec::new();
    let mut speeds = Vec::new();
    for p in parts {
        let recordings = args.data.load(p)?;
        let windows: Vec<Vec<_>> = recordings.iter().map(|r| windows_of(r, &config)).collect();
        let part_speeds = LastSpeeds::of(windows.iter().flatten(), config.obs, dt);
        records.push(PartRecord {
            split: args.data.label(),
            part: p,
            stats: part_stats_of_windows(&recordings, &windows, &config),
            last_speed: part_speeds.summary(),
            above_train_p99: None,
        });
        speeds.push(part_speeds);
    }
    let train_p99 = records
        .iter()
        .position(|r| r.part == Part::Train)
        .and_then(|i| speeds[i].quantile(0.99));
    if let Some(p99) = train_p99 {
        for (r, s) in records.iter_mut().zip(&speeds) {
            if r.part != Part::Train && !s.is_empty() {
                r.above_train_p99 = Some(s.share_above(p99));
            }
        }
    }
    match args.format {
        Format::Json => {
            let json = if records.len() == 1 {
                serde_json::to_string_pretty(&records[0])
            } else {
                serde_json::to_string_pretty(&records)
            };
            say!("{}", json.map_err(|e| e.to_string())?);
        }
        Format::Table => {
            for r in &records {
                let s = &r.stats;
                say!(
                    "{} / {}: {} files, {} rows, {} agents, {} windows, {} targets (protocol {}, {}+{} frames)",
                    r.split,
                    r.part.dir(),
                    s.files,
                    s.rows,
                    s.agents,
                    s.windows,
                    s.targets,
                    s.protocol,
                    s.obs,
                    s.pred
                );
                say!(
                    "  {:<28} {:>7} {:>7} {:>7} {:>5} {:>5} {:>8} {:>8}",
                    "file",
                    "rows",
                    "agents",
                    "frames",
                    "step",
                    "gaps",
                    "windows",
                    "targets"
                );
                for f in &s.per_file {
                    let step = f
                        .frame_step
                        .map_or_else(|| "-".to_string(), |s| s.to_string());
                    say!(
                        "  {:<28} {:>7} {:>7} {:>7} {:>5} {:>5} {:>8} {:>8}",
                        f.file,
                        f.rows,
                        f.agents,
                        f.frames,
                        step,
                        f.gaps,
                        f.windows,
                        f.targets
                    );
                }
                if let Some(v) = &r.last_speed {
                    let beside = r.above_train_p99.map_or_else(String::new, |share| {
                        format!("; {:.1}% above the train part's p99", 100.0 * share)
                    });
                    say!(
                        "  targets' speed at the last observed frame (units/s): median {:.2}, p90 {:.2}, p99 {:.2}, max {:.2}{beside}",
                        v.median,
                        v.p90,
                        v.p99,
                        v.max
                    );
                }
            }
        }
    }
    Ok(())
}
