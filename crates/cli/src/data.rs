//! `rankformer data ...` and `rankformer eval --baseline ...`: the dataset side of the CLI.

use std::path::PathBuf;

use clap::{Args, Subcommand, ValueEnum};
use serde::Serialize;
use trajdata::baseline::{Baseline, evaluate};
use trajdata::eth_ucy::{Part, read_part};
use trajdata::stats::part_stats;
use trajdata::window::{Protocol, WindowConfig, windows};
use trajdata::{DATA_ENV, DataError};

/// Output format.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum Format {
    /// Aligned text for people.
    Table,
    /// One JSON record.
    Json,
}

/// Where the data is and how to cut it.
#[derive(Args, Clone)]
pub struct DataArgs {
    /// ETH/UCY root (`<root>/<split>/{train,val,test}/*.txt`), or a folder holding `eth_ucy/`.
    /// Defaults to `$RANKFORMER_DATA/eth_ucy`.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Leave-one-out split: eth, hotel, univ, zara1 or zara2.
    #[arg(long)]
    split: String,
    /// Dataset reader (only eth-ucy so far).
    #[arg(long, value_enum, default_value_t = DatasetArg::EthUcy)]
    dataset: DatasetArg,
    /// Window protocol: Social-GAN's `sgan`, or `strict` (consecutive frames only).
    #[arg(long, value_enum, default_value_t = ProtocolArg::Sgan)]
    protocol: ProtocolArg,
}

#[derive(Clone, Copy, ValueEnum)]
enum DatasetArg {
    EthUcy,
}

#[derive(Clone, Copy, ValueEnum)]
enum ProtocolArg {
    Sgan,
    Strict,
}

#[derive(Clone, Copy, ValueEnum)]
enum PartArg {
    Train,
    Val,
    Test,
}

impl DataArgs {
    fn root(&self) -> Result<PathBuf, String> {
        let root = match &self.data {
            Some(p) => p.clone(),
            None => match std::env::var_os(DATA_ENV) {
                Some(p) => PathBuf::from(p),
                None => return Err(format!("no dataset: pass --data <root> or set {DATA_ENV}")),
            },
        };
        let nested = root.join("eth_ucy");
        Ok(if nested.is_dir() && !root.join(&self.split).is_dir() {
            nested
        } else {
            root
        })
    }

    fn config(&self) -> WindowConfig {
        let protocol = match self.protocol {
            ProtocolArg::Sgan => Protocol::Sgan,
            ProtocolArg::Strict => Protocol::Strict,
        };
        WindowConfig {
            protocol,
            ..WindowConfig::default()
        }
    }
}

/// Options of `rankformer data`.
#[derive(Args)]
pub struct DataCommand {
    #[command(subcommand)]
    command: DataSub,
}

#[derive(Subcommand)]
enum DataSub {
    /// Files, rows, agents, frame step and gaps, windows and target agents per part.
    Stats(StatsArgs),
}

#[derive(Args)]
struct StatsArgs {
    #[command(flatten)]
    data: DataArgs,
    /// One part only (default: train, val and test).
    #[arg(long, value_enum)]
    part: Option<PartArg>,
    /// Output format (JSON with one part is a single record with `windows` and `targets`).
    #[arg(long, value_enum, default_value_t = Format::Table)]
    format: Format,
}

fn part(p: PartArg) -> Part {
    match p {
        PartArg::Train => Part::Train,
        PartArg::Val => Part::Val,
        PartArg::Test => Part::Test,
    }
}

fn text(e: DataError) -> String {
    e.to_string()
}

/// Runs `rankformer data ...`.
pub fn run(cmd: &DataCommand) -> Result<(), String> {
    match &cmd.command {
        DataSub::Stats(args) => stats(args),
    }
}

#[derive(Serialize)]
struct PartRecord {
    split: String,
    part: Part,
    #[serde(flatten)]
    stats: trajdata::stats::PartStats,
}

fn stats(args: &StatsArgs) -> Result<(), String> {
    let root = args.data.root()?;
    let config = args.data.config();
    let parts: Vec<Part> = match args.part {
        Some(p) => vec![part(p)],
        None => vec![Part::Train, Part::Val, Part::Test],
    };
    let mut records = Vec::new();
    for p in parts {
        let recordings = read_part(&root, &args.data.split, p).map_err(text)?;
        records.push(PartRecord {
            split: args.data.split.clone(),
            part: p,
            stats: part_stats(&recordings, &config),
        });
    }
    match args.format {
        Format::Json => {
            let json = if records.len() == 1 {
                serde_json::to_string_pretty(&records[0])
            } else {
                serde_json::to_string_pretty(&records)
            };
            println!("{}", json.map_err(|e| e.to_string())?);
        }
        Format::Table => {
            for r in &records {
                let s = &r.stats;
                println!(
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
                println!(
                    "  {:<28} {:>7} {:>7} {:>7} {:>5} {:>5} {:>8} {:>8}",
                    "file", "rows", "agents", "frames", "step", "gaps", "windows", "targets"
                );
                for f in &s.per_file {
                    let step = f
                        .frame_step
                        .map_or_else(|| "-".to_string(), |s| s.to_string());
                    println!(
                        "  {:<28} {:>7} {:>7} {:>7} {:>5} {:>5} {:>8} {:>8}",
                        f.file, f.rows, f.agents, f.frames, step, f.gaps, f.windows, f.targets
                    );
                }
            }
        }
    }
    Ok(())
}

/// Options of `rankformer eval`.
#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    data: DataArgs,
    /// Evaluate a baseline on the test part (the model's evaluation comes with the model).
    #[arg(long, value_enum)]
    baseline: BaselineArg,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    format: Format,
}

#[derive(Clone, Copy, ValueEnum)]
enum BaselineArg {
    Cv,
    Linear,
}

#[derive(Serialize)]
struct EvalRecord {
    split: String,
    protocol: String,
    model: String,
    windows: usize,
    targets: usize,
    k: usize,
    top1_ade: f64,
    top1_fde: f64,
    min_ade: f64,
    min_fde: f64,
    joint_min_ade: f64,
    joint_min_fde: f64,
}

/// Runs `rankformer eval --baseline ...`.
pub fn eval(args: &EvalArgs) -> Result<(), String> {
    let root = args.data.root()?;
    let config = args.data.config();
    let recordings = read_part(&root, &args.data.split, Part::Test).map_err(text)?;
    let windows = windows(&recordings, &config).map_err(text)?;
    let baseline = match args.baseline {
        BaselineArg::Cv => Baseline::Cv,
        BaselineArg::Linear => Baseline::Linear,
    };
    let m = evaluate(baseline, &windows, config.obs);
    let record = EvalRecord {
        split: args.data.split.clone(),
        protocol: config.protocol.name().to_string(),
        model: baseline.name().to_string(),
        windows: m.windows,
        targets: m.targets,
        k: m.k,
        top1_ade: m.top1_ade,
        top1_fde: m.top1_fde,
        min_ade: m.min_ade,
        min_fde: m.min_fde,
        joint_min_ade: m.joint_min_ade,
        joint_min_fde: m.joint_min_fde,
    };
    match args.format {
        Format::Json => println!(
            "{}",
            serde_json::to_string_pretty(&record).map_err(|e| e.to_string())?
        ),
        Format::Table => {
            println!(
                "{} on {} (test, protocol {}, {} windows, {} targets, K={}):",
                record.model,
                record.split,
                record.protocol,
                record.windows,
                record.targets,
                record.k
            );
            println!(
                "  top-1 ADE {:.3}  FDE {:.3}",
                record.top1_ade, record.top1_fde
            );
        }
    }
    Ok(())
}
