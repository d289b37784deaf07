//! Where a dataset is and how to cut it into windows: one value that names the reader, the
//! files and every setting, from which the windows of each part follow. The `rankformer`
//! binary's data flags are this struct (with the `clap` feature, its fields are the flags
//! and their doc comments the help), and a run directory stores it, so that `eval --run`
//! reads the same data the run trained on.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::cache::cached_windows;
use crate::csv_reader::{Column, CsvConfig, read_csv};
use crate::eth_ucy::{Part, part_files, read_file};
use crate::scene::SceneConfig;
use crate::simulator::{MergeConfig, simulate, to_recording};
use crate::ute::{UteColumns, paper_file_sets, read_ute, read_ute_pixels};
use crate::window::{Protocol, Window, WindowConfig, windows};
use crate::{DATA_ENV, DataError, Recording};

/// A dataset and its cut. [`Default`] is what the command line gives when no data flag
/// is passed.
///
/// ```
/// use trajdata::eth_ucy::Part;
/// use trajdata::spec::DataSpec;
///
/// let mut spec = DataSpec::default();
/// spec.use_simulator(1.0); // one simulated minute of merge-zone traffic per part
/// let train = spec.windows(Part::Train)?;
/// assert!(!train.is_empty());
/// assert_eq!(spec.scene_config()?.dt, 0.5);
/// assert_eq!(spec.parts(), [Part::Train, Part::Val, Part::Test]);
/// # Ok::<(), trajdata::DataError>(())
/// ```
#[cfg_attr(feature = "clap", derive(clap::Args))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DataSpec {
    /// Dataset root. eth-ucy: `<root>/<split>/{train,val,test}/*.txt` (or a folder holding
    /// `eth_ucy/`; default `$RANKFORMER_DATA/eth_ucy`); csv: `<root>/[<split>/]<part>/*`;
    /// ute: a folder with the SQM site CSVs.
    #[cfg_attr(feature = "clap", arg(long))]
    pub data: Option<PathBuf>,
    /// eth-ucy leave-one-out split (eth, hotel, univ, zara1, zara2); optional sub-folder for csv.
    #[cfg_attr(feature = "clap", arg(long))]
    pub split: Option<String>,
    /// Dataset reader.
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = Dataset::EthUcy))]
    pub dataset: Dataset,
    /// Window protocol for pedestrian data: Social-GAN's `sgan`, or `strict` (consecutive
    /// frames only). Vehicle data (ute, synthetic) always cuts strict chunks.
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = ProtocolChoice::Sgan))]
    pub protocol: ProtocolChoice,
    /// csv: columns of frame (or time), agent id, x, y — 0-based indices or header names.
    #[cfg_attr(
        feature = "clap",
        arg(long, value_delimiter = ',', default_value = "0,1,2,3")
    )]
    pub columns: Vec<String>,
    /// csv: field delimiter (`tab`, `comma`, `semicolon`, or one character).
    #[cfg_attr(feature = "clap", arg(long, default_value = "tab"))]
    pub delimiter: String,
    /// csv: the first line is a header.
    #[cfg_attr(feature = "clap", arg(long))]
    pub header: bool,
    /// csv: multiply coordinates by this (e.g. metres per pixel).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 1.0))]
    pub scale: f64,
    /// csv: the frame column holds seconds; frames are `round(time / time-step)`.
    #[cfg_attr(feature = "clap", arg(long))]
    pub time_step: Option<f64>,
    /// Observed frames (default 8 for pedestrians; 5 s of steps for vehicles).
    #[cfg_attr(feature = "clap", arg(long))]
    pub obs: Option<usize>,
    /// Predicted frames (default 12 for pedestrians; 5 s of steps for vehicles).
    #[cfg_attr(feature = "clap", arg(long))]
    pub pred: Option<usize>,
    /// A window counts only with at least this many target agents (default 2 for pedestrians,
    /// the sgan protocol; 1 for vehicles).
    #[cfg_attr(feature = "clap", arg(long))]
    pub min_targets: Option<usize>,
    /// ute: header names of the vehicle id, time, longitudinal and lateral columns.
    #[cfg_attr(
        feature = "clap",
        arg(
            long,
            value_delimiter = ',',
            default_value = "VehicleID,Time(s),x-axis position(m),y-axis position(m)"
        )
    )]
    pub ute_columns: Vec<String>,
    /// ute-pixels: metres per pixel of the drone image.
    #[cfg_attr(feature = "clap", arg(long))]
    pub pixel_scale: Option<f64>,
    /// ute, synthetic: seconds per frame after resampling.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 0.5))]
    pub step: f64,
    /// synthetic: simulation seed (val and test use seed + 1 and seed + 2). Its own flag:
    /// `train --seed` is the training seed.
    #[cfg_attr(
        feature = "clap",
        arg(long = "sim-seed", id = "sim_seed", default_value_t = 0)
    )]
    pub seed: u64,
    /// synthetic: simulated minutes per part.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 10.0))]
    pub sim_minutes: f64,
    /// Cache the cut windows in this file (bincode); reused only while every input file and
    /// setting is unchanged.
    #[cfg_attr(feature = "clap", arg(long))]
    pub cache: Option<PathBuf>,
}

/// Which reader a [`DataSpec`] uses.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Dataset {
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

/// The window protocol of pedestrian data (a [`Protocol`] as a flag value).
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProtocolChoice {
    /// Social-GAN's cut.
    Sgan,
    /// Consecutive frames only.
    Strict,
}

impl Default for DataSpec {
    /// ETH/UCY from `$RANKFORMER_DATA`, no split, every setting at its flag's default.
    fn default() -> Self {
        Self {
            data: None,
            split: None,
            dataset: Dataset::EthUcy,
            protocol: ProtocolChoice::Sgan,
            columns: ["0", "1", "2", "3"].map(String::from).to_vec(),
            delimiter: "tab".into(),
            header: false,
            scale: 1.0,
            time_step: None,
            obs: None,
            pred: None,
            min_targets: None,
            ute_columns: [
                "VehicleID",
                "Time(s)",
                "x-axis position(m)",
                "y-axis position(m)",
            ]
            .map(String::from)
            .to_vec(),
            pixel_scale: None,
            step: 0.5,
            seed: 0,
            sim_minutes: 10.0,
            cache: None,
        }
    }
}

/// A request that cannot be served, as a [`DataError`].
fn invalid(message: impl Into<String>) -> DataError {
    DataError::Invalid {
        message: message.into(),
    }
}

impl DataSpec {
    /// The dataset root: `data` (for ETH/UCY, its `eth_ucy/` folder when it holds one and
    /// not the split), else `$RANKFORMER_DATA/eth_ucy`.
    ///
    /// # Errors
    /// No `data` and, for ETH/UCY, no `$RANKFORMER_DATA`.
    pub fn root(&self) -> Result<PathBuf, DataError> {
        match (&self.data, self.dataset) {
            (Some(p), Dataset::EthUcy) => {
                let nested = p.join("eth_ucy");
                let split = self.split.as_deref().unwrap_or("");
                Ok(if nested.is_dir() && !p.join(split).is_dir() {
                    nested
                } else {
                    p.clone()
                })
            }
            (Some(p), _) => Ok(p.clone()),
            (None, Dataset::EthUcy) => match std::env::var_os(DATA_ENV) {
                Some(p) => Ok(PathBuf::from(p).join("eth_ucy")),
                None => Err(invalid(format!(
                    "no dataset: pass --data <root> or set {DATA_ENV}"
                ))),
            },
            (None, _) => Err(invalid("no dataset: pass --data <root>")),
        }
    }

    /// Whether nothing chose a dataset (then `train` uses the built-in simulator).
    pub fn is_unset(&self) -> bool {
        self.data.is_none() && self.split.is_none() && self.dataset == Dataset::EthUcy
    }

    /// Sets the minimum target count unless it is set.
    pub fn default_min_targets(&mut self, n: usize) {
        self.min_targets.get_or_insert(n);
    }

    /// Sets the ETH/UCY split unless one is set (for commands with a default split: with
    /// `RANKFORMER_DATA` set and no `--split`, they still run).
    pub fn default_split(&mut self, split: &str) {
        if self.dataset == Dataset::EthUcy && self.split.is_none() {
            self.set_split(split);
        }
    }

    /// Sets the split.
    pub fn set_split(&mut self, split: &str) {
        self.split = Some(split.to_string());
    }

    /// Switches to the built-in simulator with `minutes` of traffic per part.
    pub fn use_simulator(&mut self, minutes: f64) {
        self.dataset = Dataset::Synthetic;
        self.sim_minutes = minutes;
    }

    /// How windows become model inputs: the observed frames and the seconds per frame
    /// (0.4 s for ETH/UCY; `time_step`, else 0.4 s, for CSV and UTE pixels; `step` for
    /// UTE and the simulator).
    ///
    /// # Errors
    /// As [`config`](Self::config).
    pub fn scene_config(&self) -> Result<SceneConfig, DataError> {
        let dt = match self.dataset {
            Dataset::EthUcy => 0.4,
            Dataset::Csv | Dataset::UtePixels => self.time_step.unwrap_or(0.4),
            Dataset::Ute | Dataset::Synthetic => self.step,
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
            Dataset::EthUcy => self.split.clone().unwrap_or_default(),
            Dataset::Csv => self.split.clone().unwrap_or_else(|| "csv".into()),
            Dataset::Ute => "ute".into(),
            Dataset::UtePixels => "ute-pixels".into(),
            Dataset::Synthetic => "synthetic".into(),
        }
    }

    /// The window cut.
    ///
    /// # Errors
    /// A `step` that is not positive (vehicle data).
    pub fn config(&self) -> Result<WindowConfig, DataError> {
        let mut config = match self.dataset {
            Dataset::EthUcy | Dataset::Csv | Dataset::UtePixels => {
                let protocol = match self.protocol {
                    ProtocolChoice::Sgan => Protocol::Sgan,
                    ProtocolChoice::Strict => Protocol::Strict,
                };
                WindowConfig {
                    protocol,
                    ..WindowConfig::default()
                }
            }
            Dataset::Ute | Dataset::Synthetic => {
                if !(self.step.is_finite() && self.step > 0.0) {
                    return Err(invalid(format!("--step {} must be positive", self.step)));
                }
                WindowConfig::vehicle_chunks(5.0, 5.0, self.step)
            }
        };
        config.obs = self.obs.unwrap_or(config.obs);
        config.pred = self.pred.unwrap_or(config.pred);
        config.min_targets = self.min_targets.unwrap_or(config.min_targets);
        if matches!(self.dataset, Dataset::Ute | Dataset::Synthetic) {
            config.stride = config.obs + config.pred;
        }
        Ok(config)
    }

    fn ute_columns(&self) -> Result<UteColumns, DataError> {
        match self.ute_columns.as_slice() {
            [vehicle, time, x, y] => Ok(UteColumns {
                vehicle: vehicle.clone(),
                time: time.clone(),
                x: x.clone(),
                y: y.clone(),
            }),
            other => Err(invalid(format!(
                "--ute-columns needs 4 names (vehicle,time,x,y), got {}",
                other.len()
            ))),
        }
    }

    fn csv_config(&self) -> Result<CsvConfig, DataError> {
        let delimiter = match self.delimiter.as_str() {
            "tab" | "\\t" => b'\t',
            "comma" => b',',
            "semicolon" => b';',
            d if d.len() == 1 => d.as_bytes()[0],
            d => {
                return Err(invalid(format!(
                    "--delimiter `{d}`: use tab, comma, semicolon or one character"
                )));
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
                invalid(format!(
                    "--columns needs 4 entries (frame,agent,x,y), got {}",
                    self.columns.len()
                ))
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
    ///
    /// # Errors
    /// A missing split or folder, a folder without files, a part the dataset does not have.
    pub fn files(&self, part: Part) -> Result<Vec<PathBuf>, DataError> {
        match self.dataset {
            Dataset::EthUcy => {
                let Some(split) = &self.split else {
                    return Err(invalid(
                        "--split is required for eth-ucy (eth, hotel, univ, zara1, zara2)",
                    ));
                };
                part_files(&self.root()?, split, part)
            }
            Dataset::Csv | Dataset::UtePixels => {
                let root = self.root()?;
                let dir = match &self.split {
                    Some(s) => root.join(s).join(part.dir()),
                    None => root.join(part.dir()),
                };
                let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
                    .map_err(|source| DataError::Io {
                        path: dir.clone(),
                        source,
                    })?
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.is_file())
                    .collect();
                files.sort();
                if files.is_empty() {
                    return Err(invalid(format!("{}: no files", dir.display())));
                }
                Ok(files)
            }
            Dataset::Ute => {
                let sets = paper_file_sets(&self.root()?)?;
                match part {
                    Part::Train => Ok(sets.train),
                    Part::Test => Ok(sets.test),
                    Part::Val => Err(invalid(
                        "the paper's UTE setup has no validation files (train and test only)",
                    )),
                }
            }
            Dataset::Synthetic => Ok(Vec::new()),
        }
    }

    /// The recordings of one part.
    ///
    /// # Errors
    /// As [`files`](Self::files), and every reader's error naming the file and line.
    pub fn load(&self, part: Part) -> Result<Vec<Recording>, DataError> {
        let files = self.files(part)?;
        match self.dataset {
            Dataset::EthUcy => {
                let recordings: Vec<Recording> = files
                    .iter()
                    .map(|f| read_file(f))
                    .collect::<Result<_, _>>()?;
                if recordings.iter().all(|r| r.rows.is_empty()) {
                    return Err(invalid(format!(
                        "{}: every file is empty",
                        self.root()?.display()
                    )));
                }
                Ok(recordings)
            }
            Dataset::Csv => {
                let config = self.csv_config()?;
                files.iter().map(|f| read_csv(f, &config)).collect()
            }
            Dataset::Ute => {
                let columns = self.ute_columns()?;
                files
                    .iter()
                    .map(|f| read_ute(f, &columns, self.step))
                    .collect()
            }
            Dataset::UtePixels => {
                let Some(scale) = self.pixel_scale else {
                    return Err(invalid(
                        "--pixel-scale <metres per pixel> is required for ute-pixels",
                    ));
                };
                files.iter().map(|f| read_ute_pixels(f, scale)).collect()
            }
            Dataset::Synthetic => {
                if !(self.sim_minutes.is_finite() && self.sim_minutes > 0.0) {
                    return Err(invalid(format!(
                        "--sim-minutes {} must be positive",
                        self.sim_minutes
                    )));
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
                    return Err(invalid(format!(
                        "--step {} must be a multiple of the simulator's {} s",
                        self.step, sim.dt
                    )));
                }
                let name = format!("merge-seed{}-{}.csv", sim.seed, part.dir());
                Ok(vec![to_recording(&simulate(&sim), self.step, &name)])
            }
        }
    }

    /// The windows of one part, through the cache when one is given.
    ///
    /// # Errors
    /// As [`load`](Self::load), and the cache's errors.
    pub fn windows(&self, part: Part) -> Result<Vec<Window>, DataError> {
        let config = self.config()?;
        let compute = || windows(&self.load(part)?, &config);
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
        cached_windows(cache, &files, &settings, compute).map(|(w, _)| w)
    }

    /// The windows of `part` played backwards in time, one per window of `forward` (the
    /// part's [`windows`](Self::windows)), in its order ([`crate::reversal`]).
    ///
    /// # Errors
    /// As [`load`](Self::load), and [`DataError::Invalid`] if `forward` is not this part's.
    pub fn reversed_windows(
        &self,
        part: Part,
        forward: &[Window],
    ) -> Result<Vec<Window>, DataError> {
        crate::reversal::reversed_partners(forward, &self.load(part)?, &self.config()?)
    }

    /// The windows of `part` walked at each of `rates` ([`crate::pace`]): per rate, one entry
    /// per window of `forward` (the part's [`windows`](Self::windows)), in its order, `None`
    /// where the paced window would have too few targets.
    ///
    /// # Errors
    /// As [`load`](Self::load), and [`DataError::Invalid`] for a rate that is not positive
    /// or a `forward` that is not this part's.
    pub fn paced_windows(
        &self,
        part: Part,
        forward: &[Window],
        rates: &[f64],
    ) -> Result<Vec<Vec<Option<Window>>>, DataError> {
        let recordings = self.load(part)?;
        let config = self.config()?;
        rates
            .iter()
            .map(|&r| crate::pace::paced_partners(forward, &recordings, &config, r))
            .collect()
    }

    fn dataset_name(&self) -> &'static str {
        match self.dataset {
            Dataset::EthUcy => "eth-ucy",
            Dataset::Csv => "csv",
            Dataset::Ute => "ute",
            Dataset::UtePixels => "ute-pixels",
            Dataset::Synthetic => "synthetic",
        }
    }

    /// The parts the dataset has (UTE: train and test).
    pub fn parts(&self) -> Vec<Part> {
        match self.dataset {
            Dataset::Ute => vec![Part::Train, Part::Test],
            _ => vec![Part::Train, Part::Val, Part::Test],
        }
    }
}
