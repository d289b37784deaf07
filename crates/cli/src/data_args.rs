//! Where the data is and how to cut it: the data flags every subcommand shares.

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use serde::{Deserialize, Serialize};
use trajdata::cache::cached_windows;
use trajdata::csv_reader::{Column, CsvConfig, read_csv};
use trajdata::eth_ucy::{Part, part_files, read_file};
use trajdata::scene::SceneConfig;
use trajdata::simulator::{MergeConfig, simulate, to_recording};
use trajdata::ute::{UteColumns, paper_file_sets, read_ute, read_ute_pixels};
use trajdata::window::{Protocol, Window, WindowConfig, windows};
use trajdata::{DATA_ENV, DataError, Recording};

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
    /// synthetic: simulation seed (val and test use seed + 1 and seed + 2). Its own flag:
    /// `train --seed` is the training seed.
    #[arg(long = "sim-seed", id = "sim_seed", default_value_t = 0)]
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

/// A part of a split on the command line.
#[derive(Clone, Copy, ValueEnum)]
pub enum PartArg {
    Train,
    Val,
    Test,
}

impl DataArgs {
    pub fn root(&self) -> Result<PathBuf, String> {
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

    /// No data flag given: every field at its command-line default.
    pub fn unset() -> Self {
        #[derive(clap::Parser)]
        struct Only {
            #[command(flatten)]
            data: DataArgs,
        }
        <Only as clap::Parser>::parse_from(["rankformer"]).data
    }

    /// Whether no flag chose a dataset (then `train` uses the built-in simulator).
    pub fn is_unset(&self) -> bool {
        self.data.is_none() && self.split.is_none() && self.dataset == DatasetArg::EthUcy
    }

    /// Sets the minimum target count unless a flag set it.
    pub fn default_min_targets(&mut self, n: usize) {
        self.min_targets.get_or_insert(n);
    }

    /// Sets the ETH/UCY split unless a flag set one (for commands with a default split:
    /// with `RANKFORMER_DATA` set and no `--split`, they still run).
    pub fn default_split(&mut self, split: &str) {
        if self.dataset == DatasetArg::EthUcy && self.split.is_none() {
            self.set_split(split);
        }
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
    pub fn files(&self, part: Part) -> Result<Vec<PathBuf>, String> {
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
    pub fn load(&self, part: Part) -> Result<Vec<Recording>, String> {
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

    pub fn parts(&self) -> Vec<Part> {
        match self.dataset {
            DatasetArg::Ute => vec![Part::Train, Part::Test],
            _ => vec![Part::Train, Part::Val, Part::Test],
        }
    }
}

/// Options of `rankformer data`.
/// The trajdata part a command-line part names.
pub fn part(p: PartArg) -> Part {
    match p {
        PartArg::Train => Part::Train,
        PartArg::Val => Part::Val,
        PartArg::Test => Part::Test,
    }
}

fn text(e: DataError) -> String {
    e.to_string()
}
