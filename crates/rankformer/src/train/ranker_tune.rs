//! Training the path ranker alone, on a trained model's frozen proposals.
//!
//! Joint training moves the K proposals while the ranker learns to choose among them, and
//! `L_prob` stays near `ln K` for most of a run (`docs/results-tried.md`). This phase starts
//! from a trained model, freezes the trajectory branch (encoder, decoder, intention embeddings:
//! every parameter outside `ranker.*`) and trains only the ranker by `L_prob` (ε = 0: the
//! winner itself, or the run's soft target when it sets `ranker_temperature`) on the training
//! windows, validating after every epoch. The best epoch on
//! validation ([`RankerSelect`]: top-1 ADE by default) is kept — epoch 0, the model as it
//! came, included — so the phase can only pick a model that validates at least as well as
//! the one it started from.

use std::time::Instant;

use nn::ParamStore;
use nn::optim::{AdamW, AdamWConfig, LrSchedule};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use trajdata::batch::{augmentation, shuffled};
use trajdata::metrics::Metrics;

use super::config::RunConfig;
use super::error::{TrainError, clip_checked};
use super::pass::{Descend, LossSpec, forward_backward, training_input};
use super::trainer::TrainData;
use crate::model::RankFormer;
use crate::predict::evaluate;

/// The prefix of the parameters this phase trains.
pub const RANKER_PREFIX: &str = "ranker.";

/// How the ranker-only phase trains (the rest — batch, context cap, rotation, distance,
/// clipping, weight decay, final learning-rate fraction — is the run's own `[train]`).
#[derive(Clone, Debug, PartialEq)]
pub struct RankerTuneConfig {
    /// Passes over the training windows.
    pub epochs: u64,
    /// Peak learning rate (linear warm-up over the first 5% of steps, cosine decay after).
    pub lr: f64,
    /// Seed of the batch order and of rotation angles (when the run rotates).
    pub seed: u64,
    /// What "best on validation" means.
    pub select: RankerSelect,
}

/// The validation figure the phase keeps the best epoch by (lower is better for both).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RankerSelect {
    /// Top-1 ADE: the mode the ranker puts first (the paper's inference).
    Top1Ade,
    /// `−ln π` of each target's min-ADE mode (`Metrics::ranker_nll`): the probabilities
    /// themselves, for users who weigh the K modes rather than take the first.
    RankerNll,
}

impl RankerSelect {
    /// The figure of `m` this selection minimises.
    pub fn of(self, m: &Metrics) -> f64 {
        match self {
            Self::Top1Ade => m.top1_ade,
            Self::RankerNll => m.ranker_nll,
        }
    }
}

impl RankerTuneConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// A message naming the flag.
    pub fn validate(&self) -> Result<(), String> {
        if self.epochs == 0 {
            return Err("--epochs must be at least 1".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err("--lr must be a positive number".into());
        }
        Ok(())
    }
}

/// One epoch of the phase (epoch 0: the model as it came, before any step).
#[derive(Clone, Debug, PartialEq)]
pub struct RankerTuneEpoch {
    /// Epoch, 0 for the starting point.
    pub epoch: u64,
    /// Mean `L_prob` over the epoch's steps (`None` for epoch 0).
    pub prob_loss: Option<f64>,
    /// Validation metrics after the epoch.
    pub val: Metrics,
    /// Seconds since the phase started.
    pub seconds: f64,
}

/// What the phase gives back.
pub struct RankerTuned {
    /// The weights of the best epoch on validation (the input's for epoch 0).
    pub store: ParamStore<f32>,
    /// That epoch.
    pub best_epoch: u64,
    /// Every epoch, 0 first.
    pub epochs: Vec<RankerTuneEpoch>,
    /// Optimiser steps taken.
    pub steps: u64,
}

/// Trains the `ranker.*` parameters of the model `config` describes, starting from `store`,
/// on `data.train`; validates on `data.val` after every epoch and keeps the best. `on_epoch`
/// sees each epoch as it ends.
///
/// # Errors
/// [`TrainError::Config`] for an invalid tuning config or a `store` that does not fit
/// `config`; [`TrainError::EmptySplit`] for no training or validation windows;
/// [`TrainError::NonFinite`] naming the step where `L_prob` or its gradient stopped being
/// finite.
pub fn tune_ranker(
    config: &RunConfig,
    store: &ParamStore<f32>,
    data: &TrainData,
    tune: &RankerTuneConfig,
    on_epoch: &mut dyn FnMut(&RankerTuneEpoch),
) -> Result<RankerTuned, TrainError> {
    tune.validate().map_err(TrainError::Config)?;
    if data.train.is_empty() || data.val.is_empty() {
        return Err(TrainError::EmptySplit(
            "ranker tuning needs training and validation windows".into(),
        ));
    }
    // The same network with the ranker's inputs detached, so L_prob's backward pass stops at
    // the ranker (the parameters are the same ones: `separate_ranker` adds none).
    let mut model_config = config.model.clone();
    model_config.separate_ranker = true;
    let mut shapes = ParamStore::<f32>::new();
    let model = RankFormer::new(
        &mut shapes,
        &model_config,
        &mut ChaCha8Rng::seed_from_u64(0),
    );
    let fits = shapes.len() == store.len()
        && shapes
            .iter()
            .zip(store.iter())
            .all(|(a, b)| a.name == b.name && a.value.shape() == b.value.shape());
    if !fits {
        return Err(TrainError::Config(
            "the weights do not fit the run's [model] config".into(),
        ));
    }
    let trainable: Vec<bool> = store
        .iter()
        .map(|p| p.name.starts_with(RANKER_PREFIX))
        .collect();
    let t = &config.train;
    let steps_per_epoch = data.train.len().div_ceil(t.batch_scenes) as u64;
    let total = tune.epochs * steps_per_epoch;
    let schedule = LrSchedule {
        base: tune.lr,
        warmup: (total / 20).max(1),
        total,
        final_fraction: t.final_lr_fraction,
    };
    let mut optimizer = AdamW::new(
        AdamWConfig {
            weight_decay: t.weight_decay,
            ..Default::default()
        },
        store,
    );
    let mut work = store.clone();
    let mut angles = ChaCha8Rng::seed_from_u64(tune.seed);
    let started = Instant::now();
    let validate =
        |w: &ParamStore<f32>| evaluate(&model, w, &data.val, &data.scene, t.eval_batch_scenes);
    let first = RankerTuneEpoch {
        epoch: 0,
        prob_loss: None,
        val: validate(&work),
        seconds: started.elapsed().as_secs_f64(),
    };
    on_epoch(&first);
    let mut best = (tune.select.of(&first.val), 0, work.clone());
    let mut epochs = vec![first];
    let mut step = 0u64;
    for epoch in 1..=tune.epochs {
        let (mut sum, mut n) = (0.0f64, 0u64);
        for indices in shuffled(data.train.len(), tune.seed, epoch).chunks(t.batch_scenes) {
            let x = training_input(
                indices.iter().map(|&i| {
                    (
                        &data.train[i],
                        augmentation(&mut angles, t.rotate, t.mirror, t.scale_augment),
                    )
                }),
                &data.scene,
                t,
                &model_config,
            );
            step += 1;
            if !x.target.iter().any(|&is| is) {
                continue;
            }
            let pass =
                forward_backward(&model, &work, &x, step, LossSpec::of(t, 0.0, Descend::Prob));
            let (prob, mut grads) = (pass.prob as f64, pass.grads);
            clip_checked(&mut grads, t.clip_norm, ("L_prob", prob), step, epoch - 1)?;
            optimizer.update_masked(&mut work, &grads, schedule.at(step), &trainable);
            sum += prob;
            n += 1;
        }
        let record = RankerTuneEpoch {
            epoch,
            prob_loss: (n > 0).then(|| sum / n as f64),
            val: validate(&work),
            seconds: started.elapsed().as_secs_f64(),
        };
        on_epoch(&record);
        let figure = tune.select.of(&record.val);
        if figure < best.0 {
            best = (figure, epoch, work.clone());
        }
        epochs.push(record);
    }
    Ok(RankerTuned {
        store: best.2,
        best_epoch: best.1,
        epochs,
        steps: step,
    })
}
