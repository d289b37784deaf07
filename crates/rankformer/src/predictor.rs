//! The library entry point: load a model once, then turn plain observed tracks
//! (`agent, frame, x, y`) into K trajectories with probabilities per agent, in world
//! coordinates.

use std::collections::BTreeMap;
use std::path::Path;

use nn::ParamStore;
use trajdata::eth_ucy::{MAX_COORDINATE, MAX_EXACT_INTEGER, coordinate_in_range};
use trajdata::scene::SceneConfig;
use trajdata::window::{Window, WindowAgent};

use crate::input::Decode;
use crate::model::RankFormer;
use crate::predict::predict_windows;
use crate::train::RunConfig;
use crate::train::checkpoint::{CheckpointError, load_model};

/// One observed position of one agent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// The agent's id (as the tracker numbers it).
    pub agent: i64,
    /// The frame number (any regular numbering: 0, 10, 20, … or 1, 2, 3, …).
    pub frame: i64,
    /// World x.
    pub x: f64,
    /// World y.
    pub y: f64,
}

/// The K predicted futures of one agent.
#[derive(Clone, Debug, PartialEq)]
pub struct Forecast {
    /// The agent's id.
    pub agent: i64,
    /// The last observed frame: the futures start one frame step after it.
    pub after_frame: i64,
    /// `K` trajectories of `T_pred` world positions each, one frame step apart.
    pub modes: Vec<Vec<[f64; 2]>>,
    /// The probability of each mode (they sum to 1).
    pub probs: Vec<f64>,
}

impl Forecast {
    /// The index of the most probable mode (the top-1 prediction).
    pub fn top(&self) -> usize {
        crate::predict::most_probable(&self.probs)
    }
}

/// What [`Predictor::predict`] returns: the forecasts, and the agents it could not predict.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Forecasts {
    /// Per agent observed at the latest frame with enough history, ordered by id.
    pub agents: Vec<Forecast>,
    /// Agents observed at the latest frame with fewer than [`MIN_HISTORY`] observed frames
    /// in the window (no velocity yet): context for the others, not predicted.
    pub too_short: Vec<i64>,
}

/// The fewest observed frames (within the model's observation window) an agent needs to be
/// predicted: two give a velocity.
pub const MIN_HISTORY: usize = 2;

/// Why observations could not be predicted.
#[derive(Debug)]
pub enum PredictError {
    /// The checkpoint could not be loaded.
    Checkpoint(CheckpointError),
    /// No observation was given.
    Empty,
    /// Observation `index` is unusable (a NaN or out-of-range coordinate, a repeated
    /// agent and frame, a frame off the step grid).
    Invalid {
        /// Its position in the input slice.
        index: usize,
        /// What is wrong.
        message: String,
    },
    /// Only one distinct frame: no frame step and no velocity can be known.
    OneFrame,
}

impl std::fmt::Display for PredictError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Checkpoint(e) => e.fmt(f),
            Self::Empty => write!(f, "no observations to predict from"),
            Self::Invalid { index, message } => write!(f, "observation {index}: {message}"),
            Self::OneFrame => write!(
                f,
                "every observation is of one frame: at least two frames are needed for a \
                 frame step and a velocity"
            ),
        }
    }
}

impl std::error::Error for PredictError {}

/// A loaded model that predicts from observed tracks.
pub struct Predictor {
    model: RankFormer,
    store: ParamStore<f32>,
    scene: SceneConfig,
    frame_step: Option<i64>,
}

impl Predictor {
    /// Loads a checkpoint (`best.safetensors` of a run, or a shipped model).
    ///
    /// # Errors
    /// [`PredictError::Checkpoint`] if the file is unreadable or not a rankformer checkpoint.
    pub fn load(path: &Path) -> Result<Self, PredictError> {
        let loaded = load_model(path).map_err(PredictError::Checkpoint)?;
        Ok(Self::new(loaded.model, loaded.store, &loaded.config))
    }

    /// A predictor over a model already in memory (`config` is the run's: its `obs`, `pred`
    /// and `dt` set the window).
    pub fn new(model: RankFormer, store: ParamStore<f32>, config: &RunConfig) -> Self {
        let scene = SceneConfig {
            obs: config.model.obs,
            dt: config.model.dt,
            ..SceneConfig::default()
        };
        Self {
            model,
            store,
            scene,
            frame_step: None,
        }
    }

    /// Fixes the frame step (frame numbers between two consecutive model frames, e.g. 10 on
    /// ETH/UCY). Without it the step is the smallest gap between two distinct observed
    /// frames.
    ///
    /// # Panics
    /// If `step` is not positive.
    pub fn with_frame_step(mut self, step: i64) -> Self {
        assert!(
            step > 0,
            "Predictor::with_frame_step: step {step} is not positive"
        );
        self.frame_step = Some(step);
        self
    }

    /// Observed frames `T_hist` the model reads.
    pub fn observed_frames(&self) -> usize {
        self.scene.obs
    }

    /// Predicted frames `T_pred` of every mode.
    pub fn predicted_frames(&self) -> usize {
        self.model.config().pred
    }

    /// Modes `K` of every forecast.
    pub fn modes(&self) -> usize {
        self.model.config().k
    }

    /// Predicts every agent observed at the latest frame of `observations` from the last
    /// `T_hist` frames (earlier ones are ignored; agents seen in the window but not at its
    /// last frame are context). Deterministic.
    ///
    /// # Errors
    /// [`PredictError`] for no observations, a single frame, a NaN or out-of-range
    /// coordinate, an agent observed twice in one frame, or a frame off the step grid;
    /// never a panic.
    ///
    /// # Example
    /// ```
    /// use rand::SeedableRng;
    /// use rankformer::predictor::{Observation, Predictor};
    /// use rankformer::train::RunConfig;
    ///
    /// // An untrained model for the sake of the example; `Predictor::load` reads a trained one.
    /// let config = RunConfig::from_toml("").unwrap();
    /// let mut store = nn::ParamStore::new();
    /// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    /// let model = rankformer::RankFormer::new(&mut store, &config.model, &mut rng);
    /// let predictor = Predictor::new(model, store, &config);
    /// // Two people walking, frames 10 apart (ETH/UCY's numbering).
    /// let tracks: Vec<Observation> = (0..8)
    ///     .flat_map(|t| {
    ///         let frame = 10 * t;
    ///         [
    ///             Observation { agent: 1, frame, x: 0.5 * t as f64, y: 0.0 },
    ///             Observation { agent: 2, frame, x: 4.0, y: 3.0 - 0.4 * t as f64 },
    ///         ]
    ///     })
    ///     .collect();
    /// let out = predictor.predict(&tracks).unwrap();
    /// assert_eq!(out.agents.len(), 2);
    /// let first = &out.agents[0];
    /// assert_eq!((first.agent, first.after_frame), (1, 70));
    /// assert_eq!(first.modes.len(), predictor.modes());
    /// assert_eq!(first.modes[0].len(), predictor.predicted_frames());
    /// assert!((first.probs.iter().sum::<f64>() - 1.0).abs() < 1e-5);
    /// ```
    pub fn predict(&self, observations: &[Observation]) -> Result<Forecasts, PredictError> {
        if observations.is_empty() {
            return Err(PredictError::Empty);
        }
        let invalid = |index: usize, message: String| PredictError::Invalid { index, message };
        for (i, o) in observations.iter().enumerate() {
            if o.frame.unsigned_abs() as f64 > MAX_EXACT_INTEGER {
                return Err(invalid(
                    i,
                    format!("agent {}: frame {} is beyond ±2^53", o.agent, o.frame),
                ));
            }
            for (axis, v) in [("x", o.x), ("y", o.y)] {
                if !coordinate_in_range(v) {
                    return Err(invalid(
                        i,
                        format!(
                            "agent {} at frame {}: {axis} = {v} is not a finite coordinate \
                             within ±{MAX_COORDINATE:e}",
                            o.agent, o.frame
                        ),
                    ));
                }
            }
        }
        let mut frames: Vec<i64> = observations.iter().map(|o| o.frame).collect();
        frames.sort_unstable();
        frames.dedup();
        let last = *frames.last().expect("observations are not empty");
        let step = match self.frame_step {
            Some(s) => s,
            None => frames
                .windows(2)
                .map(|w| w[1] - w[0])
                .min()
                .ok_or(PredictError::OneFrame)?,
        };
        let (obs, pred) = (self.scene.obs, self.predicted_frames());
        // Frames within ±2^53 and a step below 2^54: the window's frames fit an i64 unless
        // the step itself is absurd, which is an error, not an overflow.
        let fits = |n: usize| {
            step.checked_mul(n as i64)
                .is_some_and(|s| s.unsigned_abs() <= 1 << 60)
        };
        if !(fits(obs - 1) && fits(pred)) {
            return Err(PredictError::Invalid {
                index: 0,
                message: format!(
                    "frame step {step} is too large for a window of {obs} + {pred} frames"
                ),
            });
        }
        let first = last - step * (obs as i64 - 1);
        let mut tracks: BTreeMap<i64, Vec<Option<[f64; 2]>>> = BTreeMap::new();
        for (i, o) in observations.iter().enumerate() {
            if o.frame < first {
                continue;
            }
            if (o.frame - first) % step != 0 {
                return Err(invalid(
                    i,
                    format!(
                        "agent {}: frame {} is off the grid of frame step {step} ending at \
                         frame {last}",
                        o.agent, o.frame
                    ),
                ));
            }
            let t = ((o.frame - first) / step) as usize;
            let track = tracks
                .entry(o.agent)
                .or_insert_with(|| vec![None; obs + pred]);
            if track[t].replace([o.x, o.y]).is_some() {
                return Err(invalid(
                    i,
                    format!("agent {} is observed twice in frame {}", o.agent, o.frame),
                ));
            }
        }
        let mut out = Forecasts::default();
        let mut predicted = Vec::new();
        for (&id, track) in &tracks {
            if track[obs - 1].is_some() {
                if track[..obs].iter().flatten().count() >= MIN_HISTORY {
                    predicted.push(id);
                } else {
                    out.too_short.push(id);
                }
            }
        }
        if predicted.is_empty() {
            return Ok(out);
        }
        let window = Window {
            file: "observations".into(),
            frames: (0..(obs + pred) as i64).map(|t| first + t * step).collect(),
            agents: tracks
                .into_iter()
                .map(|(id, positions)| WindowAgent {
                    id,
                    positions,
                    target: false,
                })
                .collect(),
        };
        let mut windows = predict_windows(
            &self.model,
            &self.store,
            std::slice::from_ref(&window),
            &self.scene,
            1,
            Decode::All,
        );
        let w = windows.pop().expect("one window in, one out");
        for (a, &id) in w.ids.iter().enumerate() {
            if predicted.binary_search(&id).is_err() {
                continue;
            }
            out.agents.push(Forecast {
                agent: id,
                after_frame: last,
                modes: w.world_modes(a),
                probs: w.agents[a].probs.clone(),
            });
        }
        out.agents.sort_by_key(|f| f.agent);
        Ok(out)
    }
}
