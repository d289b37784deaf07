//! `rankformer eval`: a checkpoint (or a baseline) on a split's test part, the paper-style
//! table with constant velocity and linear beside it.

use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};
use serde::Serialize;
use trajdata::baseline::{Baseline, evaluate};
use trajdata::window::{Window, WindowConfig};

use crate::data_args::PartArg;
use trajdata::spec::DataSpec;

/// Options of `rankformer eval`.
#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    data: DataSpec,
    /// A checkpoint (`best.safetensors` or `last.safetensors`) to evaluate; its config comes
    /// from the file's metadata.
    #[arg(long, conflicts_with_all = ["run", "baseline"])]
    checkpoint: Option<PathBuf>,
    /// A shipped model by name (`eth`, `hotel`, `univ`, `zara1`, `zara2`, `sim`: see
    /// `models/README.md`) or a checkpoint's path; unless data flags are given, it reads
    /// the data it was trained for (ETH/UCY from `$RANKFORMER_DATA`).
    #[arg(long, conflicts_with_all = ["checkpoint", "run", "baseline"])]
    model: Option<String>,
    /// A run directory: its best checkpoint and, unless data flags are given, the data it
    /// trained on.
    #[arg(long, conflicts_with = "baseline")]
    run: Option<PathBuf>,
    /// Evaluate only a baseline (no model).
    #[arg(long, value_enum)]
    baseline: Option<BaselineArg>,
    /// With --run: a folder holding one run per split (`<dir>/<split>/`, the five ETH/UCY
    /// splits): the five-split table with the average.
    #[arg(long, requires = "run")]
    all_splits: bool,
    /// Evaluate every target alone: each test window is split into one window per target
    /// with its neighbours removed. The difference from a normal evaluation is what the
    /// model draws from the other agents (none for a `--no-spatial` model; the baselines
    /// never use them). Joint metrics then equal per-agent ones.
    #[arg(long)]
    isolate: bool,
    /// Which part of the split to evaluate: `test` (the default, what results report) or
    /// `val` (the training scenes' held-out frames, where choices are made).
    #[arg(long, value_enum, default_value_t = PartArg::Test)]
    part: PartArg,
    /// Predict each window also reflected and average the two (`model.mirror_average`),
    /// whatever the checkpoint's config says.
    #[arg(long)]
    mirror_average: bool,
    /// Output format.
    #[arg(long, value_enum, default_value_t = EvalFormat::Table)]
    format: EvalFormat,
}

/// Output format of `eval`.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum EvalFormat {
    /// The paper-style table.
    Table,
    /// One JSON record (a list with --all-splits).
    Json,
    /// One CSV row per model (and split).
    Csv,
}

#[derive(Clone, Copy, ValueEnum)]
enum BaselineArg {
    Cv,
    Linear,
}

/// One evaluated model: what was evaluated, then the metrics (`windows`, `targets`, `k`,
/// `top1_ade`, `top1_fde`, `min_ade`, `min_fde`, `joint_min_ade`, `joint_min_fde`).
#[derive(Serialize, Clone)]
struct EvalRecord {
    split: String,
    protocol: String,
    model: String,
    #[serde(flatten)]
    metrics: trajdata::metrics::Metrics,
}

/// A split's evaluation: the model (if any) and the baselines on the same windows.
#[derive(Serialize, Clone)]
struct SplitReport {
    #[serde(flatten)]
    main: EvalRecord,
    baselines: Vec<EvalRecord>,
    /// The part of the split evaluated (`test`, `val` or `train`).
    part: &'static str,
    /// Every target was evaluated alone (`--isolate`).
    isolated: bool,
}

/// Runs `rankformer eval`.
pub fn run(args: &EvalArgs) -> Result<(), String> {
    if args.all_splits {
        let root = args.run.as_ref().expect("clap requires --run");
        let mut reports = Vec::new();
        for split in trajdata::eth_ucy::SPLITS {
            let dir = root.join(split);
            let ckpt = rankformer::train::RunDir::new(&dir).best();
            reports.push(model_report(&ckpt, &args.data, true, args)?);
        }
        return print_all(&reports, args.format);
    }
    let named =
        crate::model_data::model_or_checkpoint(args.model.as_deref(), args.checkpoint.as_ref())?;
    let report = match (named, &args.run, args.baseline) {
        (Some(ckpt), _, _) => model_report(&ckpt, &args.data, false, args)?,
        (None, Some(run), _) => model_report(
            &rankformer::train::RunDir::new(run).best(),
            &args.data,
            true,
            args,
        )?,
        (None, None, Some(b)) => {
            let config = args.data.config()?;
            let windows = maybe_isolated(
                args.data.windows(crate::data_args::part(args.part))?,
                args.isolate,
            );
            let baseline = match b {
                BaselineArg::Cv => Baseline::Cv,
                BaselineArg::Linear => Baseline::Linear,
            };
            SplitReport {
                main: baseline_record(&args.data, &config, baseline, &windows),
                baselines: Vec::new(),
                part: crate::data_args::part(args.part).dir(),
                isolated: args.isolate,
            }
        }
        (None, None, None) => {
            return Err(
                "eval needs --model <name>, --checkpoint <file>, --run <dir> or --baseline \
                 cv|linear"
                    .into(),
            );
        }
    };
    print_one(&report, args.format)
}

fn baseline_record(
    data: &DataSpec,
    config: &WindowConfig,
    baseline: Baseline,
    windows: &[Window],
) -> EvalRecord {
    EvalRecord {
        split: data.label(),
        protocol: config.protocol.name().to_string(),
        model: baseline.name().to_string(),
        metrics: evaluate(baseline, windows, config.obs),
    }
}

/// The windows as they are, or (with `isolate`) one window per target holding it alone.
fn maybe_isolated(windows: Vec<Window>, isolate: bool) -> Vec<Window> {
    if !isolate {
        return windows;
    }
    windows.iter().flat_map(Window::isolated_targets).collect()
}

/// Evaluates a checkpoint on the part `args.part` (the test part unless told), with CV and
/// linear beside it. With `data_from_run`, the data flags default to the run's own; with
/// `args.isolate`, every target is evaluated alone; with `args.mirror_average`, the model
/// averages each window with its reflection.
fn model_report(
    ckpt: &Path,
    flags: &DataSpec,
    data_from_run: bool,
    args: &EvalArgs,
) -> Result<SplitReport, String> {
    let mut m = crate::model_data::load(ckpt, flags, data_from_run)?;
    if args.mirror_average {
        m.set_mirror_average(true);
    }
    let windows = maybe_isolated(
        m.data.windows(crate::data_args::part(args.part))?,
        args.isolate,
    );
    if windows.is_empty() {
        return Err(format!(
            "{}: the {} part has no window",
            m.data.label(),
            crate::data_args::part(args.part).dir()
        ));
    }
    m.check_memory(&windows)?;
    let metrics = m.evaluate(&windows);
    Ok(SplitReport {
        main: EvalRecord {
            split: m.data.label(),
            protocol: m.windows.protocol.name().to_string(),
            model: "rankformer".into(),
            metrics,
        },
        baselines: [Baseline::Cv, Baseline::Linear]
            .into_iter()
            .map(|b| baseline_record(&m.data, &m.windows, b, &windows))
            .collect(),
        part: crate::data_args::part(args.part).dir(),
        isolated: args.isolate,
    })
}

const CSV_HEADER: &str = "model,split,protocol,windows,targets,k,top1_ade,top1_fde,min_ade,min_fde,joint_min_ade,joint_min_fde,top1_hit_rate,ranker_nll,top1_mode_share,best_fixed_hit_rate";

fn csv_row(r: &EvalRecord) -> String {
    let m = &r.metrics;
    format!(
        "{},{},{},{},{},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4}",
        r.model,
        r.split,
        r.protocol,
        m.windows,
        m.targets,
        m.k,
        m.top1_ade,
        m.top1_fde,
        m.min_ade,
        m.min_fde,
        m.joint_min_ade,
        m.joint_min_fde,
        m.top1_hit_rate,
        m.ranker_nll,
        m.top1_mode_share,
        m.best_fixed_hit_rate
    )
}

fn table_row(r: &EvalRecord) -> String {
    let m = &r.metrics;
    let min = |v: f64| {
        if m.k > 1 {
            format!("{v:>9.3}")
        } else {
            format!("{:>9}", "—")
        }
    };
    format!(
        "  {:<12} {:>9.3} {:>9.3} {} {}",
        r.model,
        m.top1_ade,
        m.top1_fde,
        min(m.min_ade),
        min(m.min_fde)
    )
}

fn print_one(report: &SplitReport, format: EvalFormat) -> Result<(), String> {
    let all: Vec<&EvalRecord> = std::iter::once(&report.main)
        .chain(&report.baselines)
        .collect();
    match format {
        EvalFormat::Json => say!(
            "{}",
            serde_json::to_string_pretty(report).map_err(|e| e.to_string())?
        ),
        EvalFormat::Csv => {
            say!("{CSV_HEADER}");
            for r in all {
                say!("{}", csv_row(r));
            }
        }
        EvalFormat::Table => {
            let m = &report.main.metrics;
            say!(
                "{} {} (protocol {}, {} windows, {} targets{}; metres):",
                report.main.split,
                report.part,
                report.main.protocol,
                m.windows,
                m.targets,
                if report.isolated {
                    ", each target alone"
                } else {
                    ""
                }
            );
            say!(
                "  {:<12} {:>9} {:>9} {:>9} {:>9}",
                "model",
                "top-1 ADE",
                "top-1 FDE",
                format!("minADE_{}", m.k),
                format!("minFDE_{}", m.k)
            );
            for r in all {
                say!("{}", table_row(r));
            }
            if m.k > 1 {
                say!(
                    "  the most probable mode is the best of the {} for {:.1}% of targets \
                     (a uniform guess: {:.1}%; the best fixed mode index: {:.1}%)",
                    m.k,
                    100.0 * m.top1_hit_rate,
                    100.0 / m.k as f64,
                    100.0 * m.best_fixed_hit_rate
                );
                say!(
                    "  ranker: −ln π of the best mode {:.3} (uniform: ln {} = {:.3}); one mode \
                     index is the most probable for {:.1}% of targets",
                    m.ranker_nll,
                    m.k,
                    (m.k as f64).ln(),
                    100.0 * m.top1_mode_share
                );
            }
        }
    }
    Ok(())
}

fn print_all(reports: &[SplitReport], format: EvalFormat) -> Result<(), String> {
    match format {
        EvalFormat::Json => say!(
            "{}",
            serde_json::to_string_pretty(reports).map_err(|e| e.to_string())?
        ),
        EvalFormat::Csv => {
            say!("{CSV_HEADER}");
            for r in reports {
                for e in std::iter::once(&r.main).chain(&r.baselines) {
                    say!("{}", csv_row(e));
                }
            }
        }
        EvalFormat::Table => {
            let k = reports.first().map_or(0, |r| r.main.metrics.k);
            say!(
                "ETH/UCY {}, top-1 ADE/FDE and minADE_{k}/minFDE_{k} (metres; protocol {}):",
                reports.first().map_or("test", |r| r.part),
                reports.first().map_or("", |r| r.main.protocol.as_str())
            );
            let models: Vec<String> = reports
                .first()
                .map(|r| {
                    std::iter::once(&r.main)
                        .chain(&r.baselines)
                        .map(|e| e.model.clone())
                        .collect()
                })
                .unwrap_or_default();
            print!("  {:<8}", "split");
            for m in &models {
                print!(" {:>23}", format!("{m} top-1"));
            }
            say!(" {:>23}", format!("rankformer min_{k}"));
            let mut sums = vec![[0.0f64; 2]; models.len() + 1];
            for r in reports {
                print!("  {:<8}", r.main.split);
                for (i, e) in std::iter::once(&r.main).chain(&r.baselines).enumerate() {
                    print!(
                        " {:>23}",
                        format!("{:.3}/{:.3}", e.metrics.top1_ade, e.metrics.top1_fde)
                    );
                    sums[i][0] += e.metrics.top1_ade;
                    sums[i][1] += e.metrics.top1_fde;
                }
                let m = &r.main.metrics;
                say!(" {:>23}", format!("{:.3}/{:.3}", m.min_ade, m.min_fde));
                sums[models.len()][0] += m.min_ade;
                sums[models.len()][1] += m.min_fde;
            }
            let n = reports.len().max(1) as f64;
            print!("  {:<8}", "average");
            for s in &sums {
                print!(" {:>23}", format!("{:.3}/{:.3}", s[0] / n, s[1] / n));
            }
            say!();
        }
    }
    Ok(())
}
