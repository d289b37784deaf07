//! The training loop: seeded, resumable, within a time budget.

use std::time::Instant;

use nn::ParamStore;
use nn::optim::{AdamW, AdamWConfig, LrSchedule, WeightAverage};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use trajdata::metrics::Metrics;
use trajdata::scene::SceneConfig;
use trajdata::window::Window;

use super::balance::{WindowSize, contiguous_share, window_cost};
use super::checkpoint::{load_resumable, save_resumable, save_weights};
use super::collective::{Collective, SingleProcess};
use super::config::RunConfig;
use super::error::TrainError;
use super::run_dir::RunDir;
use super::shard_pools::ShardPools;
use super::state::{EpochRecord, TrainState};
use crate::model::RankFormer;
use crate::predict::accumulate_on;

mod budget;
mod events;
mod step;

use budget::{BUDGET_MARGIN, CALIBRATION_STEPS, CALIBRATION_WARMUP};
pub use events::{Event, TrainSummary};

/// The windows a run trains and validates on.
pub struct TrainData {
    /// Training windows.
    pub train: Vec<Window>,
    /// `train` played backwards, window for window (`DataSpec::reversed_windows`), when
    /// `train.reverse_augment > 0`; else empty.
    pub train_reversed: Vec<Window>,
    /// `train` walked at each rate of `trajdata::pace::pace_rates(train.pace_augment)`,
    /// window for window (`DataSpec::paced_windows`; `None` where a paced window has too few
    /// targets), when `train.pace_augment > 1`; else empty.
    pub train_paced: Vec<Vec<Option<Window>>>,
    /// Validation windows (best-checkpoint selection).
    pub val: Vec<Window>,
    /// How windows become scenes.
    pub scene: SceneConfig,
}

/// A run in progress.
struct Trainer<'a> {
    config: RunConfig,
    data: &'a TrainData,
    /// The ranks training together (one process: [`SingleProcess`]).
    group: &'a dyn Collective,
    /// Target agents of each training window (each rank weighs its share of a batch by them).
    target_counts: Vec<usize>,
    /// Estimated work of each training window (a batch is split among ranks by it).
    train_costs: Vec<u64>,
    /// Agents and targets of each training window (a rank's share is cut into shards of
    /// windows of similar size by them).
    train_sizes: Vec<WindowSize>,
    /// Estimated work of each validation window (validation is split by it).
    val_costs: Vec<u64>,
    step_seconds: f64,
    reduce_seconds: f64,
    session_steps: u64,
    /// Rank 0's clock (run seconds) as of the latest step: every rank decides budgets on it.
    root_clock: f64,
    dir: RunDir,
    model: RankFormer,
    store: ParamStore<f32>,
    /// Per parameter of `store`: whether the optimiser steps it (the anchors are frozen).
    trainable: Vec<bool>,
    optimizer: AdamW,
    /// The moving average of the weights (`train.ema_decay > 0`): what validation scores
    /// and `best` holds.
    average: Option<WeightAverage>,
    state: TrainState,
    steps_per_epoch: u64,
    session_start: Instant,
    seconds_at_start: f64,
    /// Seconds of the latest validation pass.
    last_val_seconds: f64,
    /// Rank 0's hold on the run directory: a second training into it is refused.
    _lock: Option<nn::fs::DirLock>,
    /// The pools a step's shards run on, one thread each.
    shard_pools: ShardPools,
}

/// The anchors of a new run (`[K, 2·T_pred]`): the k-means centres of the training targets'
/// futures relative to the trajectory base, drawn from the run's seed.
fn kmeans_anchors(
    config: &RunConfig,
    data: &TrainData,
) -> Result<autograd::Tensor<f32>, TrainError> {
    let m = &config.model;
    let rows = crate::anchors::base_residuals(&data.train, &data.scene, m, config.train.mirror);
    let centres = crate::anchors::kmeans(&rows, 2 * m.pred, m.k, config.train.seed)
        .map_err(|e| TrainError::Config(format!("model.anchors: {e}")))?;
    Ok(autograd::Tensor::from_vec(
        centres.into_iter().map(|v| v as f32).collect(),
        &[m.k, 2 * m.pred],
    ))
}

/// On resume: the run directory's `config.toml` and `best.safetensors` (where present) must
/// be of the run that `last.safetensors` continues (`saved`, its config), so that a checkpoint
/// copied in from another run is refused instead of mixing two runs in one directory.
fn check_run_files_agree(dir: &RunDir, saved: &RunConfig) -> Result<(), TrainError> {
    let foreign = |file: &std::path::Path, diff: Vec<String>| {
        TrainError::Config(format!(
            "--resume: {} is not of the run in {} ({} ≠ checkpoint): {}; resume the run \
             it belongs to, or start a new one with another --out",
            dir.last().display(),
            dir.root().display(),
            file.display(),
            diff.join("; ")
        ))
    };
    let config = dir.config();
    if config.exists() {
        let text = std::fs::read_to_string(&config).map_err(|source| TrainError::Io {
            path: config.clone(),
            source,
        })?;
        let recorded = RunConfig::from_toml(&text)
            .map_err(|e| TrainError::Config(format!("{}: {e}", config.display())))?;
        let diff = recorded.differences(saved);
        if !diff.is_empty() {
            return Err(foreign(&config, diff));
        }
    }
    let best = dir.best();
    if best.exists() {
        let diff = crate::train::checkpoint::read_config(&best)?.differences(saved);
        if !diff.is_empty() {
            return Err(foreign(&best, diff));
        }
    }
    Ok(())
}

/// Trains `config` on `data` into `dir` (created if needed). With `resume`, continues the run
/// saved in `dir` exactly where its last checkpoint left it; `config` must then equal the
/// run's own.
///
/// # Errors
/// [`TrainError`] for an invalid or contradicting config, an empty split, a diverging loss
/// (naming the step) or a file that cannot be written or read.
pub fn train(
    config: &RunConfig,
    data: &TrainData,
    dir: &RunDir,
    resume: bool,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<TrainSummary, TrainError> {
    train_on(config, data, dir, resume, on_event, &SingleProcess)
}

/// [`train`] as one rank of a data-parallel group: every rank holds the whole model and all
/// windows, takes its share of every global batch, balanced by estimated cost (the batch is
/// the same whatever the number of ranks), and the gradients are summed over ranks with one
/// call per step on a single flat buffer, weighted so the sum is the whole batch's gradient.
/// Validation is sharded and its sums added. Only rank 0 writes files; every rank gets the
/// same events.
///
/// # Errors
/// As [`train`].
pub fn train_on(
    config: &RunConfig,
    data: &TrainData,
    dir: &RunDir,
    resume: bool,
    on_event: &mut dyn FnMut(Event<'_>),
    group: &dyn Collective,
) -> Result<TrainSummary, TrainError> {
    config.train.validate().map_err(TrainError::Config)?;
    config.model.validate().map_err(TrainError::Config)?;
    if data.train.is_empty() {
        return Err(TrainError::EmptySplit(
            "the training part has no window to train on".into(),
        ));
    }
    if data.val.is_empty() {
        return Err(TrainError::EmptySplit(
            "the validation part has no window to validate on".into(),
        ));
    }
    if config.train.reverse_augment > 0.0 && data.train_reversed.len() != data.train.len() {
        return Err(TrainError::Config(format!(
            "train.reverse_augment = {} needs each of the {} training windows played backwards \
             (got {})",
            config.train.reverse_augment,
            data.train.len(),
            data.train_reversed.len()
        )));
    }
    if config.train.pace_augment > 1.0
        && (data.train_paced.len() != trajdata::pace::PACE_LEVELS - 1
            || data.train_paced.iter().any(|p| p.len() != data.train.len()))
    {
        return Err(TrainError::Config(format!(
            "train.pace_augment = {} needs each of the {} training windows at {} other paces",
            config.train.pace_augment,
            data.train.len(),
            trajdata::pace::PACE_LEVELS - 1
        )));
    }
    let (obs, pred) = (config.model.obs, config.model.pred);
    if config.train.partial_targets > pred {
        return Err(TrainError::Config(format!(
            "train.partial_targets = {} asks for more future frames than the model predicts \
             ({pred})",
            config.train.partial_targets
        )));
    }
    if config.train.partial_targets > 0 && config.model.anchors != crate::anchors::Anchors::None {
        return Err(TrainError::Config(
            "train.partial_targets: anchored modes (model.anchors) pick winners by whole \
             futures; train without one of the two"
                .into(),
        ));
    }
    if data.scene.obs != obs {
        return Err(TrainError::Config(format!(
            "model.obs = {obs} but the data's scenes observe {} frames",
            data.scene.obs
        )));
    }
    if let Some(w) = data
        .train
        .iter()
        .chain(&data.val)
        .find(|w| w.frames.len() != obs + pred)
    {
        return Err(TrainError::Config(format!(
            "model.obs + model.pred = {} frames but window {}@{} has {}",
            obs + pred,
            w.file,
            w.start_frame(),
            w.frames.len()
        )));
    }
    check_memory(config, data)?;
    let mut trainer = Trainer::start(config, data, dir, resume, group)?;
    trainer.run(on_event)?;
    Ok(TrainSummary {
        steps: trainer.state.step,
        history: trainer.state.history.clone(),
        best: trainer.state.best,
        seconds: trainer.state.seconds,
        step_seconds: trainer.step_seconds,
        reduce_seconds: trainer.reduce_seconds,
        session_steps: trainer.session_steps,
    })
}

/// Refuses a run whose largest training step or validation batch would not fit in the
/// memory available ([`crate::memory`]), before anything is written.
fn check_memory(config: &RunConfig, data: &TrainData) -> Result<(), TrainError> {
    use crate::memory::{BatchShape, Pass, available_bytes, check};
    let (t, available) = (&config.train, available_bytes());
    let parameters = config.model.parameter_estimate() as usize;
    let step = BatchShape::of(&data.train, t.batch_scenes, t.max_agents);
    check(
        "a training step",
        &config.model,
        step,
        parameters,
        Pass::Train,
        available,
    )
    .map_err(TrainError::Config)?;
    let val = BatchShape::of(&data.val, t.eval_batch_scenes, None);
    check(
        "a validation batch",
        &config.model,
        val,
        parameters,
        Pass::Predict,
        available,
    )
    .map_err(TrainError::Config)
}

impl<'a> Trainer<'a> {
    fn start(
        config: &RunConfig,
        data: &'a TrainData,
        dir: &RunDir,
        resume: bool,
        group: &'a dyn Collective,
    ) -> Result<Self, TrainError> {
        let io = |path: std::path::PathBuf| move |source| TrainError::Io { path, source };
        std::fs::create_dir_all(dir.root()).map_err(io(dir.root().to_path_buf()))?;
        // One process writes a run directory (MPI: rank 0); what a killed write left behind
        // is removed once the directory is ours.
        let lock = if group.is_root() {
            let lock = nn::fs::DirLock::acquire(dir.root()).map_err(|e| match e {
                nn::fs::LockError::Busy { .. } => TrainError::Busy(e.to_string()),
                nn::fs::LockError::Io { path, source } => TrainError::Io { path, source },
            })?;
            nn::fs::remove_stale_temporaries(&lock).map_err(io(dir.root().to_path_buf()))?;
            Some(lock)
        } else {
            None
        };
        let mut store = ParamStore::new();
        let mut init_rng = ChaCha8Rng::seed_from_u64(config.train.seed);
        let model = RankFormer::new(&mut store, &config.model, &mut init_rng);
        let steps_per_epoch = data.train.len().div_ceil(config.train.batch_scenes) as u64;
        let decay = config.train.ema_decay;
        let (optimizer, state, average) = if resume {
            let last = dir.last();
            if !last.exists() {
                return Err(TrainError::Config(format!(
                    "--resume: {} does not exist",
                    last.display()
                )));
            }
            let saved = crate::train::checkpoint::read_config(&last)?;
            let diff = saved.differences(config);
            if !diff.is_empty() {
                return Err(TrainError::Config(format!(
                    "{} was trained with a different configuration (checkpoint ≠ now): {}",
                    last.display(),
                    diff.join("; ")
                )));
            }
            check_run_files_agree(dir, &saved)?;
            let mut average = (decay > 0.0).then(|| WeightAverage::new(decay, &store));
            let resumed =
                load_resumable(&last, &mut store, average.as_mut().map(|a| &mut a.store))?;
            if let Some(a) = &mut average {
                a.updates = resumed.state.step;
            }
            (resumed.optimizer, resumed.state, average)
        } else {
            if dir.last().exists() {
                return Err(TrainError::Config(format!(
                    "{} already holds a run; pass --resume to continue it or choose another --out",
                    dir.root().display()
                )));
            }
            let optimizer = AdamW::new(
                AdamWConfig {
                    weight_decay: config.train.weight_decay,
                    ..AdamWConfig::default()
                },
                &store,
            );
            let total_steps = if config.train.max_minutes.is_some() {
                0
            } else {
                config.train.epochs * steps_per_epoch
            };
            let state = TrainState {
                total_steps,
                ..TrainState::default()
            };
            if let Some(id) = model.anchors() {
                *store.get_mut(id) = kmeans_anchors(config, data)?;
            }
            let average = (decay > 0.0).then(|| WeightAverage::new(decay, &store));
            (optimizer, state, average)
        };
        if group.is_root() {
            nn::fs::atomic_write(&dir.config(), config.to_toml().as_bytes())
                .map_err(io(dir.config()))?;
        }
        Ok(Self {
            config: config.clone(),
            data,
            group,
            target_counts: data.train.iter().map(|w| w.targets().count()).collect(),
            train_costs: data
                .train
                .iter()
                .map(|w| window_cost(w, &config.model, config.train.max_agents))
                .collect(),
            train_sizes: data
                .train
                .iter()
                .map(|w| WindowSize::of(w, config.train.max_agents))
                .collect(),
            val_costs: data
                .val
                .iter()
                .map(|w| window_cost(w, &config.model, None))
                .collect(),
            step_seconds: 0.0,
            reduce_seconds: 0.0,
            session_steps: 0,
            root_clock: 0.0,
            dir: dir.clone(),
            trainable: store
                .iter()
                .enumerate()
                .map(|(i, _)| model.anchors().is_none_or(|a| a.index() != i))
                .collect(),
            model,
            store,
            optimizer,
            average,
            seconds_at_start: state.seconds,
            state,
            steps_per_epoch,
            session_start: Instant::now(),
            last_val_seconds: 0.0,
            _lock: lock,
            shard_pools: ShardPools::default(),
        })
    }

    fn seconds(&self) -> f64 {
        self.seconds_at_start + self.session_start.elapsed().as_secs_f64()
    }

    /// The run's seconds as every rank agrees on them (rank 0's, as of the latest step).
    fn clock(&self) -> f64 {
        if self.group.size() == 1 {
            self.seconds()
        } else {
            self.root_clock
        }
    }

    /// Rank 0's value of `v` on every rank (timings that plan a budget must agree).
    fn agree(&self, v: f64) -> f64 {
        if self.group.size() == 1 {
            return v;
        }
        let mut buf = [if self.group.is_root() { v } else { 0.0 }];
        self.group.sum_f64(&mut buf);
        buf[0]
    }

    fn schedule(&self) -> LrSchedule {
        let t = &self.config.train;
        LrSchedule {
            base: t.lr,
            warmup: t.warmup_steps,
            // While calibrating, the decay has not started: progress is taken as 0.
            total: if self.state.total_steps == 0 {
                u64::MAX / 2
            } else {
                self.state.total_steps
            },
            final_fraction: t.final_lr_fraction,
        }
    }

    fn eps(&self) -> f64 {
        if self.state.total_steps == 0 {
            self.config.train.eps_start
        } else {
            self.config
                .train
                .eps_at(self.state.step, self.state.total_steps)
        }
    }

    fn run(&mut self, on_event: &mut dyn FnMut(Event<'_>)) -> Result<(), TrainError> {
        if self.state.total_steps > 0 {
            on_event(Event::Planned {
                total_steps: self.state.total_steps,
                steps_per_epoch: self.steps_per_epoch,
                seconds_per_step: None,
            });
        }
        let mut session_steps = 0u64;
        let mut session_scenes = 0usize;
        let mut calibration_start: Option<(Instant, u64)> = None;
        let mut last_checkpoint = Instant::now();
        self.root_clock = self.agree(self.seconds());
        let mut epoch_started = (self.clock(), self.state.step);
        while !self.state.finished {
            let planned_done =
                self.state.total_steps > 0 && self.state.step >= self.state.total_steps;
            let over_budget = self
                .budget_seconds()
                .is_some_and(|b| self.clock() >= b * (1.0 - BUDGET_MARGIN / 2.0));
            let epochs_done = self.state.epoch >= self.config.train.epochs;
            if planned_done || over_budget || epochs_done {
                if over_budget && !planned_done {
                    on_event(Event::BudgetSpent {
                        step: self.state.step,
                    });
                }
                if self.state.batch_in_epoch > 0 {
                    self.end_epoch(on_event)?;
                }
                self.state.finished = true;
                self.save_last()?;
                break;
            }
            let scenes = self.step()?;
            session_steps += 1;
            session_scenes += scenes;
            let elapsed = self.session_start.elapsed().as_secs_f64();
            on_event(Event::Step {
                epoch: self.state.epoch,
                step: self.state.step,
                total_steps: self.state.total_steps,
                loss: self.state.epoch_sums[0] / self.state.epoch_sums[3].max(1.0),
                scenes_per_second: session_scenes as f64 / elapsed.max(1e-9),
            });
            if self.state.total_steps == 0 {
                if session_steps == CALIBRATION_WARMUP {
                    calibration_start = Some((Instant::now(), self.state.step));
                }
                if let Some((t0, s0)) = calibration_start
                    && self.state.step - s0 >= CALIBRATION_STEPS
                {
                    let per_step = t0.elapsed().as_secs_f64() / (self.state.step - s0) as f64;
                    let per_step = self.agree(per_step);
                    self.plan(per_step);
                    on_event(Event::Planned {
                        total_steps: self.state.total_steps,
                        steps_per_epoch: self.steps_per_epoch,
                        seconds_per_step: Some(per_step),
                    });
                }
            }
            if self.state.batch_in_epoch as u64 == self.steps_per_epoch {
                self.end_epoch(on_event)?;
                if self.budget_seconds().is_some() && !self.state.replanned {
                    // The first epoch end (its steps and its validation) is the best measure
                    // of speed: plan once more from it. After a resume the epoch may have
                    // started in an earlier session: count only this session's steps.
                    self.state.replanned = true;
                    let (t0, s0) = epoch_started;
                    let steps = (self.state.step - s0).max(1) as f64;
                    let val_seconds = self.agree(self.last_val_seconds);
                    let train_seconds = (self.clock() - t0 - val_seconds).max(0.0);
                    let per_step =
                        train_seconds / steps + val_seconds / self.steps_per_epoch as f64;
                    self.replan(per_step);
                    on_event(Event::Planned {
                        total_steps: self.state.total_steps,
                        steps_per_epoch: self.steps_per_epoch,
                        seconds_per_step: Some(per_step),
                    });
                }
                epoch_started = (self.clock(), self.state.step);
                self.save_last()?;
                last_checkpoint = Instant::now();
            } else if last_checkpoint.elapsed().as_secs_f64()
                >= self.config.train.checkpoint_seconds
            {
                self.save_last()?;
                last_checkpoint = Instant::now();
            }
        }
        Ok(())
    }

    /// Validates, records the epoch, saves `best` if it improved and rewrites `metrics.csv`.
    fn end_epoch(&mut self, on_event: &mut dyn FnMut(Event<'_>)) -> Result<(), TrainError> {
        let val_start = Instant::now();
        let m = self.validate();
        self.last_val_seconds = val_start.elapsed().as_secs_f64();
        let n = self.state.epoch_sums[3].max(1.0);
        let record = EpochRecord {
            epoch: self.state.epoch,
            step: self.state.step,
            loss: self.state.epoch_sums[0] / n,
            traj_loss: self.state.epoch_sums[1] / n,
            prob_loss: self.state.epoch_sums[2] / n,
            eps: self.eps(),
            lr: self.schedule().at(self.state.step.max(1)),
            val_top1_ade: m.top1_ade,
            val_top1_fde: m.top1_fde,
            val_min_ade: m.min_ade,
            val_min_fde: m.min_fde,
            seconds: self.seconds(),
        };
        let figure = self.config.train.select.of(&m);
        let best = self.state.best.is_none_or(|(b, _)| figure < b);
        if best {
            self.state.best = Some((figure, self.state.epoch));
        }
        if best && self.group.is_root() {
            let val = serde_json::to_string(&m).expect("metrics serialise");
            save_weights(
                &self.dir.best(),
                self.scored_weights(),
                &self.config,
                &[
                    ("rankformer.epoch", self.state.epoch.to_string()),
                    ("rankformer.step", self.state.step.to_string()),
                    ("rankformer.val", val),
                ],
            )?;
        }
        self.state.history.push(record);
        self.state.epoch += 1;
        self.state.batch_in_epoch = 0;
        self.state.epoch_sums = [0.0; 4];
        if self.group.is_root() {
            let path = self.dir.metrics();
            nn::fs::atomic_write(&path, self.state.metrics_csv().as_bytes())
                .map_err(|source| TrainError::Io { path, source })?;
        }
        on_event(Event::Epoch {
            record: self.state.history.last().expect("just pushed"),
            best,
        });
        Ok(())
    }

    /// Validation metrics: each rank evaluates its share of the windows, the sums are added.
    fn validate(&mut self) -> Metrics {
        let val = &self.data.val;
        let mine = contiguous_share(&self.val_costs, self.group.rank(), self.group.size());
        // On the training shards' threads: their heaps already hold the memory a batch needs.
        let scored = self.average.as_ref().map_or(&self.store, |a| &a.store);
        let acc = accumulate_on(
            &mut self.shard_pools,
            &self.model,
            scored,
            &val[mine],
            &self.data.scene,
            self.config.train.eval_batch_scenes,
        );
        if self.group.size() == 1 {
            return acc.finish();
        }
        let k = self.config.model.k;
        let mut sums = acc.sums(k);
        self.group.sum_f64(&mut sums);
        trajdata::metrics::MetricsAccumulator::from_sums(&sums, k).finish()
    }

    /// The weights that validation scores and `best` keeps: the average when there is one.
    fn scored_weights(&self) -> &ParamStore<f32> {
        self.average.as_ref().map_or(&self.store, |a| &a.store)
    }

    fn save_last(&mut self) -> Result<(), TrainError> {
        self.state.seconds = self.seconds();
        if !self.group.is_root() {
            return Ok(());
        }
        save_resumable(
            &self.dir.last(),
            &self.store,
            &self.optimizer,
            self.average.as_ref().map(|a| &a.store),
            &self.config,
            &self.state,
        )?;
        Ok(())
    }
}
