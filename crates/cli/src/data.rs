//! `rankformer data ...` and `rankformer eval --baseline ...`: the dataset side of the CLI.

use std::path::PathBuf;

use clap::{Args, Subcommand, ValueEnum};
use serde::{Deserialize, Serialize};
use trajdata::baseline::{Baseline, evaluate};
use trajdata::cache::cached_windows;
use trajdata::csv_reader::{Column, CsvConfig, read_csv};
use trajdata::eth_ucy::{Part, part_files, read_file};
use trajdata::scene::SceneConfig;
use trajdata::simulator::{MergeConfig, simulate, to_recording};
use trajdata::stats::part_stats;
use trajdata::ute::{UteColumns, paper_file_sets, read_ute, read_ute_pixels};
use trajdata::window::{Protocol, Window, WindowConfig, windows};
use trajdata::{DATA_ENV, DataError, Recording};

/// Output format.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum Format {
    /// Aligned text for people.
    Table,
    /// One JSON record.
    Json,
}

/// Where the data is and how to cut it. Serialised into a run's config so `--resume` and
/// `eval --run` read the same data.
#[derive(Args, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DataArgs {
    /// Dataset root. eth-ucy: `<root>/<split>/{train,val,test}/*.txt` (or a folder holding
    /// `eth_ucy/`; default `$RANKFORMER_DATA/eth_ucy`); csv: `<root>/[<split>/]<part>/*`;
    /// ute: a folder with the SQM site CSVs.
    #[arg(long)]
    data: Option<PathBuf>,
    /// eth-ucy leave-one-out split (eth, hotel, univ, zara1, zara2); optional sub-folder for csv.
    #[arg(long)]
    split: Option<String>,
    /// Dataset reader.
    #[arg(long, value_enum, default_value_t = DatasetArg::EthUcy)]
    dataset: DatasetArg,
    /// Window protocol for pedestrian data: Social-GAN's `sgan`, or `strict` (consecutive
    /// frames only). Vehicle data (ute, synthetic) always cuts strict chunks.
    #[arg(long, value_enum, default_value_t = ProtocolArg::Sgan)]
    protocol: ProtocolArg,
    /// csv: columns of frame (or time), agent id, x, y — 0-based indices or header names.
    #[arg(long, value_delimiter = ',', default_value = "0,1,2,3")]
    columns: Vec<String>,
    /// csv: field delimiter (`tab`, `comma`, `semicolon`, or one character).
    #[arg(long, default_value = "tab")]
    delimiter: String,
    /// csv: the first line is a header.
    #[arg(long)]
    header: bool,
    /// csv: multiply coordinates by this (e.g. metres per pixel).
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
    /// csv: the frame column holds seconds; frames are `round(time / time-step)`.
    #[arg(long)]
    time_step: Option<f64>,
    /// Observed frames (default 8 for pedestrians; 5 s of steps for vehicles).
    #[arg(long)]
    obs: Option<usize>,
    /// Predicted frames (default 12 for pedestrians; 5 s of steps for vehicles).
    #[arg(long)]
    pred: Option<usize>,
    /// A window counts only with at least this many target agents (default 2 for pedestrians,
    /// the sgan protocol; 1 for vehicles).
    #[arg(long)]
    min_targets: Option<usize>,
    /// ute: header names of the vehicle id, time, longitudinal and lateral columns.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "VehicleID,Time(s),x-axis position(m),y-axis position(m)"
    )]
    ute_columns: Vec<String>,
    /// ute-pixels: metres per pixel of the drone image.
    #[arg(long)]
    pixel_scale: Option<f64>,
    /// ute, synthetic: seconds per frame after resampling.
    #[arg(long, default_value_t = 0.5)]
    step: f64,
    /// synthetic: simulation seed (val and test use seed + 1 and seed + 2).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// synthetic: simulated minutes per part.
    #[arg(long, default_value_t = 10.0)]
    sim_minutes: f64,
    /// Cache the cut windows in this file (bincode); reused only while every input file and
    /// setting is unchanged.
    #[arg(long)]
    cache: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
enum DatasetArg {
    /// ETH/UCY, Social-GAN leave-one-out layout.
    EthUcy,
    /// Any CSV/TSV through `--columns`, `--delimiter`, `--header`, `--scale`.
    Csv,
    /// UTE processed CSVs, the paper's SQM file sets.
    Ute,
    /// UTE raw pixel boxes `frame,car_id,left,top,width,height` in `<root>/<part>/*.csv`.
    UtePixels,
    /// The built-in merge-zone simulator.
    Synthetic,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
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
        match (&self.data, self.dataset) {
            (Some(p), DatasetArg::EthUcy) => {
                let nested = p.join("eth_ucy");
                let split = self.split.as_deref().unwrap_or("");
                Ok(if nested.is_dir() && !p.join(split).is_dir() {
                    nested
                } else {
                    p.clone()
                })
            }
            (Some(p), _) => Ok(p.clone()),
            (None, DatasetArg::EthUcy) => match std::env::var_os(DATA_ENV) {
                Some(p) => Ok(PathBuf::from(p).join("eth_ucy")),
                None => Err(format!("no dataset: pass --data <root> or set {DATA_ENV}")),
            },
            (None, _) => Err("no dataset: pass --data <root>".into()),
        }
    }

    /// Whether no flag chose a dataset (then `train` uses the built-in simulator).
    pub fn is_unset(&self) -> bool {
        self.data.is_none() && self.split.is_none() && self.dataset == DatasetArg::EthUcy
    }

    /// Sets the minimum target count unless a flag set it.
    pub fn default_min_targets(&mut self, n: usize) {
        self.min_targets.get_or_insert(n);
    }

    /// Sets the split (for commands with a default one).
    pub fn set_split(&mut self, split: &str) {
        self.split = Some(split.to_string());
    }

    /// Switches to the built-in simulator with `minutes` of traffic per part.
    pub fn use_simulator(&mut self, minutes: f64) {
        self.dataset = DatasetArg::Synthetic;
        self.sim_minutes = minutes;
    }

    /// How windows become model inputs: the observed frames and the seconds per frame
    /// (0.4 s for ETH/UCY; `--time-step`, else 0.4 s, for CSV and UTE pixels; `--step` for
    /// UTE and the simulator).
    pub fn scene_config(&self) -> Result<SceneConfig, String> {
        let dt = match self.dataset {
            DatasetArg::EthUcy => 0.4,
            DatasetArg::Csv | DatasetArg::UtePixels => self.time_step.unwrap_or(0.4),
            DatasetArg::Ute | DatasetArg::Synthetic => self.step,
        };
        Ok(SceneConfig {
            obs: self.config()?.obs,
            dt,
            ..SceneConfig::default()
        })
    }

    /// What reports call the data.
    pub fn label(&self) -> String {
        match self.dataset {
            DatasetArg::EthUcy => self.split.clone().unwrap_or_default(),
            DatasetArg::Csv => self.split.clone().unwrap_or_else(|| "csv".into()),
            DatasetArg::Ute => "ute".into(),
            DatasetArg::UtePixels => "ute-pixels".into(),
            DatasetArg::Synthetic => "synthetic".into(),
        }
    }

    /// The window cut.
    pub fn config(&self) -> Result<WindowConfig, String> {
        let mut config = match self.dataset {
            DatasetArg::EthUcy | DatasetArg::Csv | DatasetArg::UtePixels => {
                let protocol = match self.protocol {
                    ProtocolArg::Sgan => Protocol::Sgan,
                    ProtocolArg::Strict => Protocol::Strict,
                };
                WindowConfig {
                    protocol,
                    ..WindowConfig::default()
                }
            }
            DatasetArg::Ute | DatasetArg::Synthetic => {
                if !(self.step.is_finite() && self.step > 0.0) {
                    return Err(format!("--step {} must be positive", self.step));
                }
                WindowConfig::vehicle_chunks(5.0, 5.0, self.step)
            }
        };
        config.obs = self.obs.unwrap_or(config.obs);
        config.pred = self.pred.unwrap_or(config.pred);
        config.min_targets = self.min_targets.unwrap_or(config.min_targets);
        if matches!(self.dataset, DatasetArg::Ute | DatasetArg::Synthetic) {
            config.stride = config.obs + config.pred;
        }
        Ok(config)
    }

    fn ute_columns(&self) -> Result<UteColumns, String> {
        match self.ute_columns.as_slice() {
            [vehicle, time, x, y] => Ok(UteColumns {
                vehicle: vehicle.clone(),
                time: time.clone(),
                x: x.clone(),
                y: y.clone(),
            }),
            other => Err(format!(
                "--ute-columns needs 4 names (vehicle,time,x,y), got {}",
                other.len()
            )),
        }
    }

    fn csv_config(&self) -> Result<CsvConfig, String> {
        let delimiter = match self.delimiter.as_str() {
            "tab" | "\\t" => b'\t',
            "comma" => b',',
            "semicolon" => b';',
            d if d.len() == 1 => d.as_bytes()[0],
            d => {
                return Err(format!(
                    "--delimiter `{d}`: use tab, comma, semicolon or one character"
                ));
            }
        };
        let [frame, agent, x, y]: [Column; 4] = self
            .columns
            .iter()
            .map(|c| {
                c.parse::<usize>()
                    .map_or_else(|_| Column::Name(c.clone()), Column::Index)
            })
            .collect::<Vec<_>>()
            .try_into()
            .map_err(|_| {
                format!(
                    "--columns needs 4 entries (frame,agent,x,y), got {}",
                    self.columns.len()
                )
            })?;
        Ok(CsvConfig {
            delimiter,
            has_header: self.header,
            frame,
            agent,
            x,
            y,
            scale: self.scale,
            time_step: self.time_step,
        })
    }

    /// The input files of one part (none for the simulator).
    fn files(&self, part: Part) -> Result<Vec<PathBuf>, String> {
        match self.dataset {
            DatasetArg::EthUcy => {
                let Some(split) = &self.split else {
                    return Err(
                        "--split is required for eth-ucy (eth, hotel, univ, zara1, zara2)".into(),
                    );
                };
                part_files(&self.root()?, split, part).map_err(text)
            }
            DatasetArg::Csv | DatasetArg::UtePixels => {
                let root = self.root()?;
                let dir = match &self.split {
                    Some(s) => root.join(s).join(part.dir()),
                    None => root.join(part.dir()),
                };
                let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
                    .map_err(|e| format!("{}: {e}", dir.display()))?
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.is_file())
                    .collect();
                files.sort();
                if files.is_empty() {
                    return Err(format!("{}: no files", dir.display()));
                }
                Ok(files)
            }
            DatasetArg::Ute => {
                let sets = paper_file_sets(&self.root()?).map_err(text)?;
                match part {
                    Part::Train => Ok(sets.train),
                    Part::Test => Ok(sets.test),
                    Part::Val => Err(
                        "the paper's UTE setup has no validation files (train and test only)"
                            .into(),
                    ),
                }
            }
            DatasetArg::Synthetic => Ok(Vec::new()),
        }
    }

    /// The recordings of one part.
    fn load(&self, part: Part) -> Result<Vec<Recording>, String> {
        let files = self.files(part)?;
        match self.dataset {
            DatasetArg::EthUcy => {
                let recordings: Vec<Recording> = files
                    .iter()
                    .map(|f| read_file(f).map_err(text))
                    .collect::<Result<_, _>>()?;
                if recordings.iter().all(|r| r.rows.is_empty()) {
                    return Err(format!("{}: every file is empty", self.root()?.display()));
                }
                Ok(recordings)
            }
            DatasetArg::Csv => {
                let config = self.csv_config()?;
                files
                    .iter()
                    .map(|f| read_csv(f, &config).map_err(text))
                    .collect()
            }
            DatasetArg::Ute => {
                let columns = self.ute_columns()?;
                files
                    .iter()
                    .map(|f| read_ute(f, &columns, self.step).map_err(text))
                    .collect()
            }
            DatasetArg::UtePixels => {
                let Some(scale) = self.pixel_scale else {
                    return Err(
                        "--pixel-scale <metres per pixel> is required for ute-pixels".into(),
                    );
                };
                files
                    .iter()
                    .map(|f| read_ute_pixels(f, scale).map_err(text))
                    .collect()
            }
            DatasetArg::Synthetic => {
                if !(self.sim_minutes.is_finite() && self.sim_minutes > 0.0) {
                    return Err(format!(
                        "--sim-minutes {} must be positive",
                        self.sim_minutes
                    ));
                }
                let offset = match part {
                    Part::Train => 0,
                    Part::Val => 1,
                    Part::Test => 2,
                };
                let sim = MergeConfig {
                    seed: self.seed + offset,
                    duration: self.sim_minutes * 60.0,
                    ..MergeConfig::default()
                };
                let ratio = self.step / sim.dt;
                if (ratio - ratio.round()).abs() > 1e-9 || ratio < 1.0 {
                    return Err(format!(
                        "--step {} must be a multiple of the simulator's {} s",
                        self.step, sim.dt
                    ));
                }
                let name = format!("merge-seed{}-{}.csv", sim.seed, part.dir());
                Ok(vec![to_recording(&simulate(&sim), self.step, &name)])
            }
        }
    }

    /// The windows of one part, through the cache when one is given.
    pub fn windows(&self, part: Part) -> Result<Vec<Window>, String> {
        let config = self.config()?;
        let compute =
            || -> Result<Vec<Window>, String> { windows(&self.load(part)?, &config).map_err(text) };
        let Some(cache) = &self.cache else {
            return compute();
        };
        let files = self.files(part)?;
        let settings = format!(
            "{:?} {:?} part={} config={config:?} csv={:?} {:?} header={} scale={} time_step={:?} step={} seed={} minutes={} ute={:?} px={:?}",
            self.dataset_name(),
            self.split,
            part.dir(),
            self.columns,
            self.delimiter,
            self.header,
            self.scale,
            self.time_step,
            self.step,
            self.seed,
            self.sim_minutes,
            self.ute_columns,
            self.pixel_scale
        );
        // `compute` reports in text; carried through the cache as a message-only error.
        cached_windows(cache, &files, &settings, || {
            compute().map_err(|message| DataError::Invalid { message })
        })
        .map(|(w, _)| w)
        .map_err(text)
    }

    fn dataset_name(&self) -> &'static str {
        match self.dataset {
            DatasetArg::EthUcy => "eth-ucy",
            DatasetArg::Csv => "csv",
            DatasetArg::Ute => "ute",
            DatasetArg::UtePixels => "ute-pixels",
            DatasetArg::Synthetic => "synthetic",
        }
    }

    fn parts(&self) -> Vec<Part> {
        match self.dataset {
            DatasetArg::Ute => vec![Part::Train, Part::Test],
            _ => vec![Part::Train, Part::Val, Part::Test],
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
    let config = args.data.config()?;
    let parts: Vec<Part> = match args.part {
        Some(p) => vec![part(p)],
        None => args.data.parts(),
    };
    let mut records = Vec::new();
    for p in parts {
        let recordings = args.data.load(p)?;
        records.push(PartRecord {
            split: args.data.label(),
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
    /// A checkpoint (`best.safetensors` or `last.safetensors`) to evaluate; its config comes
    /// from the file's metadata.
    #[arg(long, conflicts_with_all = ["run", "baseline"])]
    checkpoint: Option<PathBuf>,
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
}

/// Runs `rankformer eval`.
pub fn eval(args: &EvalArgs) -> Result<(), String> {
    if args.all_splits {
        let root = args.run.as_ref().expect("clap requires --run");
        let mut reports = Vec::new();
        for split in trajdata::eth_ucy::SPLITS {
            let dir = root.join(split);
            let ckpt = rankformer::train::RunDir::new(&dir).best();
            reports.push(model_report(&ckpt, &args.data, true)?);
        }
        return print_all(&reports, args.format);
    }
    let report = match (&args.checkpoint, &args.run, args.baseline) {
        (Some(ckpt), _, _) => model_report(ckpt, &args.data, false)?,
        (None, Some(run), _) => model_report(
            &rankformer::train::RunDir::new(run).best(),
            &args.data,
            true,
        )?,
        (None, None, Some(b)) => {
            let config = args.data.config()?;
            let windows = args.data.windows(Part::Test)?;
            let baseline = match b {
                BaselineArg::Cv => Baseline::Cv,
                BaselineArg::Linear => Baseline::Linear,
            };
            SplitReport {
                main: baseline_record(&args.data, &config, baseline, &windows),
                baselines: Vec::new(),
            }
        }
        (None, None, None) => {
            return Err(
                "eval needs --checkpoint <file>, --run <dir> or --baseline cv|linear".into(),
            );
        }
    };
    print_one(&report, args.format)
}

fn baseline_record(
    data: &DataArgs,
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

/// Evaluates a checkpoint on the test part, with CV and linear beside it. With
/// `data_from_run`, the data flags default to the run's own.
fn model_report(
    ckpt: &std::path::Path,
    flags: &DataArgs,
    data_from_run: bool,
) -> Result<SplitReport, String> {
    use rankformer::train::checkpoint::load_model;
    let loaded = load_model(ckpt).map_err(|e| e.to_string())?;
    let data: DataArgs = if flags.is_unset() {
        if !data_from_run && loaded.config.data.is_empty() {
            return Err(format!(
                "{}: no [data] in its config; pass --data and --split",
                ckpt.display()
            ));
        }
        loaded
            .config
            .data
            .clone()
            .try_into()
            .map_err(|e| format!("{}: its [data] table: {e}", ckpt.display()))?
    } else {
        flags.clone()
    };
    let config = data.config()?;
    let scene = data.scene_config()?;
    let m = &loaded.config.model;
    if (m.obs, m.pred) != (config.obs, config.pred) {
        return Err(format!(
            "{}: the model observes {} and predicts {} frames, the data has {} + {}",
            ckpt.display(),
            m.obs,
            m.pred,
            config.obs,
            config.pred
        ));
    }
    let windows = data.windows(Part::Test)?;
    if windows.is_empty() {
        return Err(format!("{}: the test part has no window", data.label()));
    }
    let metrics = rankformer::predict::evaluate(
        &loaded.model,
        &loaded.store,
        &windows,
        &scene,
        loaded.config.train.eval_batch_scenes,
    );
    Ok(SplitReport {
        main: EvalRecord {
            split: data.label(),
            protocol: config.protocol.name().to_string(),
            model: "rankformer".into(),
            metrics,
        },
        baselines: [Baseline::Cv, Baseline::Linear]
            .into_iter()
            .map(|b| baseline_record(&data, &config, b, &windows))
            .collect(),
    })
}

const CSV_HEADER: &str = "model,split,protocol,windows,targets,k,top1_ade,top1_fde,min_ade,min_fde,joint_min_ade,joint_min_fde,top1_hit_rate";

fn csv_row(r: &EvalRecord) -> String {
    let m = &r.metrics;
    format!(
        "{},{},{},{},{},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4}",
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
        m.top1_hit_rate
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
        EvalFormat::Json => println!(
            "{}",
            serde_json::to_string_pretty(report).map_err(|e| e.to_string())?
        ),
        EvalFormat::Csv => {
            println!("{CSV_HEADER}");
            for r in all {
                println!("{}", csv_row(r));
            }
        }
        EvalFormat::Table => {
            let m = &report.main.metrics;
            println!(
                "{} test (protocol {}, {} windows, {} targets; metres):",
                report.main.split, report.main.protocol, m.windows, m.targets
            );
            println!(
                "  {:<12} {:>9} {:>9} {:>9} {:>9}",
                "model",
                "top-1 ADE",
                "top-1 FDE",
                format!("minADE_{}", m.k),
                format!("minFDE_{}", m.k)
            );
            for r in all {
                println!("{}", table_row(r));
            }
            if m.k > 1 {
                println!(
                    "  the most probable mode is the best of the {} for {:.1}% of targets \
                     (a uniform guess: {:.1}%)",
                    m.k,
                    100.0 * m.top1_hit_rate,
                    100.0 / m.k as f64
                );
            }
        }
    }
    Ok(())
}

fn print_all(reports: &[SplitReport], format: EvalFormat) -> Result<(), String> {
    match format {
        EvalFormat::Json => println!(
            "{}",
            serde_json::to_string_pretty(reports).map_err(|e| e.to_string())?
        ),
        EvalFormat::Csv => {
            println!("{CSV_HEADER}");
            for r in reports {
                for e in std::iter::once(&r.main).chain(&r.baselines) {
                    println!("{}", csv_row(e));
                }
            }
        }
        EvalFormat::Table => {
            let k = reports.first().map_or(0, |r| r.main.metrics.k);
            println!(
                "ETH/UCY test, top-1 ADE/FDE and minADE_{k}/minFDE_{k} (metres; protocol {}):",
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
            println!(" {:>23}", format!("rankformer min_{k}"));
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
                println!(" {:>23}", format!("{:.3}/{:.3}", m.min_ade, m.min_fde));
                sums[models.len()][0] += m.min_ade;
                sums[models.len()][1] += m.min_fde;
            }
            let n = reports.len().max(1) as f64;
            print!("  {:<8}", "average");
            for s in &sums {
                print!(" {:>23}", format!("{:.3}/{:.3}", s[0] / n, s[1] / n));
            }
            println!();
        }
    }
    Ok(())
}
