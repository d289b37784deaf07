//! Checkpoints: safetensors files with the config (and, for the resumable one, the state) in
//! their metadata. Every write is atomic.

use std::collections::BTreeMap;
use std::path::Path;

use autograd::Tensor;
use nn::ParamStore;
use nn::optim::{AdamW, AdamWConfig};
use nn::weights::{
    Stored, TensorFile, WeightsError, load_params, read_tensors, save_tensors, save_tensors_as,
};

use super::config::RunConfig;
use super::state::TrainState;

/// Metadata key of the run config (TOML).
pub const CONFIG_KEY: &str = "rankformer.config";
/// Metadata key of the training state (JSON).
pub const STATE_KEY: &str = "rankformer.state";
/// Metadata key of the optimiser hyper-parameters (JSON).
pub const OPTIMIZER_KEY: &str = "rankformer.optimizer";
/// Name prefix of the optimiser's first moments.
const M_PREFIX: &str = "optimizer.m.";
/// Name prefix of the optimiser's second moments.
const V_PREFIX: &str = "optimizer.v.";
/// Prefix of the averaged weights (`train.ema_decay`) in a resumable checkpoint (under
/// `optimizer.`, so that loading a checkpoint's weights never reads them).
const AVERAGE_PREFIX: &str = "optimizer.average.";

/// Why a checkpoint cannot be used.
#[derive(Debug)]
pub enum CheckpointError {
    /// Unreadable, not safetensors, or weights that do not fit the model.
    Weights(WeightsError),
    /// Readable but its metadata or optimiser state is wrong.
    Invalid {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl std::fmt::Display for CheckpointError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Weights(e) => e.fmt(f),
            Self::Invalid { path, message } => write!(f, "{}: {message}", path.display()),
        }
    }
}

impl std::error::Error for CheckpointError {}

impl From<WeightsError> for CheckpointError {
    fn from(e: WeightsError) -> Self {
        Self::Weights(e)
    }
}

/// Saves the weights with the config (and `extra` metadata) — what `eval` and PyTorch users
/// load.
///
/// # Errors
/// If the file cannot be written.
pub fn save_weights(
    path: &Path,
    store: &ParamStore<f32>,
    config: &RunConfig,
    extra: &[(&str, String)],
) -> Result<(), CheckpointError> {
    save_weights_as(path, store, config, extra, Stored::F32)
}

/// [`save_weights`] with the values stored as `stored` (half precision for the shipped
/// models); [`load_model`] reads either.
///
/// # Errors
/// If the file cannot be written or a weight is beyond `stored`'s range.
pub fn save_weights_as(
    path: &Path,
    store: &ParamStore<f32>,
    config: &RunConfig,
    extra: &[(&str, String)],
    stored: Stored,
) -> Result<(), CheckpointError> {
    let mut meta = BTreeMap::new();
    meta.insert(CONFIG_KEY.to_string(), config.to_toml());
    for (k, v) in extra {
        meta.insert(k.to_string(), v.clone());
    }
    let named: Vec<(&str, &Tensor<f32>)> =
        store.iter().map(|p| (p.name.as_str(), &p.value)).collect();
    Ok(save_tensors_as(&named, path, &meta, stored)?)
}

/// Saves everything needed to resume: weights, optimiser moments, the averaged weights
/// when there are any, config and state.
///
/// # Errors
/// If the file cannot be written.
pub fn save_resumable(
    path: &Path,
    store: &ParamStore<f32>,
    optimizer: &AdamW,
    average: Option<&ParamStore<f32>>,
    config: &RunConfig,
    state: &TrainState,
) -> Result<(), CheckpointError> {
    let mut meta = BTreeMap::new();
    meta.insert(CONFIG_KEY.to_string(), config.to_toml());
    meta.insert(
        STATE_KEY.to_string(),
        serde_json::to_string(state).expect("state serialises"),
    );
    meta.insert(
        OPTIMIZER_KEY.to_string(),
        serde_json::to_string(&(optimizer.config.clone(), optimizer.step))
            .expect("optimizer config serialises"),
    );
    let moments: Vec<(String, Tensor<f32>)> = optimizer
        .moments()
        .flat_map(|(name, m, v)| {
            [
                (
                    format!("{M_PREFIX}{name}"),
                    Tensor::from_vec(m.to_vec(), &[m.len()]),
                ),
                (
                    format!("{V_PREFIX}{name}"),
                    Tensor::from_vec(v.to_vec(), &[v.len()]),
                ),
            ]
        })
        .collect();
    let averaged: Vec<(String, &Tensor<f32>)> = average
        .into_iter()
        .flat_map(|a| a.iter())
        .map(|p| (format!("{AVERAGE_PREFIX}{}", p.name), &p.value))
        .collect();
    let mut named: Vec<(&str, &Tensor<f32>)> =
        store.iter().map(|p| (p.name.as_str(), &p.value)).collect();
    named.extend(moments.iter().map(|(n, t)| (n.as_str(), t)));
    named.extend(averaged.iter().map(|(n, t)| (n.as_str(), *t)));
    Ok(save_tensors(&named, path, &meta)?)
}

/// The run config stored in a checkpoint.
///
/// # Errors
/// If the file is unreadable or has no valid config.
pub fn read_config(path: &Path) -> Result<RunConfig, CheckpointError> {
    let meta = nn::weights::read_metadata(path)?;
    config_of(path, &meta)
}

fn config_of(path: &Path, meta: &BTreeMap<String, String>) -> Result<RunConfig, CheckpointError> {
    let text = meta
        .get(CONFIG_KEY)
        .ok_or_else(|| CheckpointError::Invalid {
            path: path.to_path_buf(),
            message: format!("no `{CONFIG_KEY}` in the metadata: not a rankformer checkpoint"),
        })?;
    let config = RunConfig::from_toml(text).map_err(|message| CheckpointError::Invalid {
        path: path.to_path_buf(),
        message: format!("metadata `{CONFIG_KEY}`: {message}"),
    })?;
    config
        .model
        .validate()
        .map_err(|message| CheckpointError::Invalid {
            path: path.to_path_buf(),
            message: format!("metadata `{CONFIG_KEY}`: {message}"),
        })?;
    Ok(config)
}

/// Loads weights into `store` (built from the checkpoint's own config) and returns the
/// file's metadata. Optimiser tensors, if present, are ignored.
///
/// # Errors
/// If the file is unreadable or its tensors do not match `store`.
pub fn load_weights(
    path: &Path,
    store: &mut ParamStore<f32>,
) -> Result<BTreeMap<String, String>, CheckpointError> {
    let TensorFile { tensors, metadata } = read_tensors(path)?;
    let weights: BTreeMap<String, Tensor<f32>> = tensors
        .into_iter()
        .filter(|(n, _)| !n.starts_with("optimizer."))
        .collect();
    load_params(store, &weights, path)?;
    Ok(metadata)
}

/// A resumable checkpoint, read back.
pub struct Resumed {
    /// The config it was trained with.
    pub config: RunConfig,
    /// Where training was.
    pub state: TrainState,
    /// The optimiser.
    pub optimizer: AdamW,
}

/// Loads a resumable checkpoint into `store` (which must be built from the same config),
/// and its averaged weights into `average` when one is given.
///
/// # Errors
/// If the file is unreadable, lacks state, optimiser moments or (when `average` is given)
/// averaged weights, or does not fit `store`.
pub fn load_resumable(
    path: &Path,
    store: &mut ParamStore<f32>,
    average: Option<&mut ParamStore<f32>>,
) -> Result<Resumed, CheckpointError> {
    let TensorFile {
        mut tensors,
        metadata,
    } = read_tensors(path)?;
    let invalid = |message: String| CheckpointError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    let config = config_of(path, &metadata)?;
    let state: TrainState = serde_json::from_str(
        metadata
            .get(STATE_KEY)
            .ok_or_else(|| invalid(format!("no `{STATE_KEY}`: not a resumable checkpoint")))?,
    )
    .map_err(|e| invalid(format!("metadata `{STATE_KEY}`: {e}")))?;
    let (opt_config, opt_step): (AdamWConfig, u64) = serde_json::from_str(
        metadata
            .get(OPTIMIZER_KEY)
            .ok_or_else(|| invalid(format!("no `{OPTIMIZER_KEY}`")))?,
    )
    .map_err(|e| invalid(format!("metadata `{OPTIMIZER_KEY}`: {e}")))?;
    let mut moments = BTreeMap::new();
    let mut averaged = BTreeMap::new();
    tensors.retain(|name, t| {
        if let Some(rest) = name.strip_prefix(AVERAGE_PREFIX) {
            averaged.insert(rest.to_string(), t.clone());
            false
        } else if let Some(rest) = name.strip_prefix(M_PREFIX) {
            moments.entry(rest.to_string()).or_insert((None, None)).0 = Some(t.data().to_vec());
            false
        } else if let Some(rest) = name.strip_prefix(V_PREFIX) {
            moments.entry(rest.to_string()).or_insert((None, None)).1 = Some(t.data().to_vec());
            false
        } else {
            true
        }
    });
    load_params(store, &tensors, path)?;
    if let Some(average) = average {
        if averaged.is_empty() {
            return Err(invalid(format!(
                "no averaged weights (`{AVERAGE_PREFIX}*`) although train.ema_decay is set"
            )));
        }
        load_params(average, &averaged, path)?;
    }
    let optimizer = AdamW::from_moments(opt_config, opt_step, store, |name| {
        match moments.remove(name) {
            Some((Some(m), Some(v))) => Some((m, v)),
            _ => None,
        }
    })
    .map_err(invalid)?;
    Ok(Resumed {
        config,
        state,
        optimizer,
    })
}

/// A model rebuilt from a checkpoint.
pub struct LoadedModel {
    /// The network, built from the checkpoint's own config.
    pub model: crate::model::RankFormer,
    /// Its weights.
    pub store: ParamStore<f32>,
    /// The run config in the checkpoint.
    pub config: RunConfig,
    /// The file's metadata.
    pub metadata: BTreeMap<String, String>,
}

/// Builds the model a checkpoint's config describes and loads its weights (best or last).
/// The file is read and its weight count checked against what the config can describe
/// before a model is built, so a checkpoint whose tensors belong to another (or a forged)
/// config fails at once, without building a network of the config's size.
///
/// # Errors
/// If the file is unreadable, not a rankformer checkpoint, or its tensors do not fit its
/// own config (the error lists missing, unexpected and mis-shaped names).
pub fn load_model(path: &Path) -> Result<LoadedModel, CheckpointError> {
    let TensorFile { tensors, metadata } = read_tensors(path)?;
    let config = config_of(path, &metadata)?;
    let weights: BTreeMap<String, Tensor<f32>> = tensors
        .into_iter()
        .filter(|(n, _)| !n.starts_with("optimizer."))
        .collect();
    let held: usize = weights.values().map(Tensor::numel).sum();
    let (low, high) = (
        config.model.parameter_lower_bound(),
        config.model.parameter_estimate(),
    );
    if (held as f64) < low || (held as f64) > high {
        return Err(CheckpointError::Invalid {
            path: path.to_path_buf(),
            message: format!(
                "its tensors hold {held} weights, but the model its `{CONFIG_KEY}` metadata \
                 describes has between {low:.0} and {high:.0}: weights and config do not belong \
                 together"
            ),
        });
    }
    let mut store = ParamStore::new();
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
    let model = crate::model::RankFormer::new(&mut store, &config.model, &mut rng);
    load_params(&mut store, &weights, path)?;
    Ok(LoadedModel {
        model,
        store,
        config,
        metadata,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ModelConfig;

    fn small_weights(dir: &Path, config: &RunConfig) -> std::path::PathBuf {
        let mut store = ParamStore::new();
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
        crate::model::RankFormer::new(&mut store, &config.model, &mut rng);
        let path = dir.join("small.safetensors");
        save_weights(&path, &store, config, &[]).unwrap();
        path
    }

    /// Weights saved under a config that describes a far larger network are refused by
    /// their count, before that network is built; with their own config they load.
    #[test]
    fn weights_of_another_config_are_refused_before_the_model_is_built() {
        let dir = std::env::temp_dir().join(format!("rankformer-ckpt-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let small = RunConfig {
            model: ModelConfig {
                d_model: 16,
                ffn: 32,
                ..ModelConfig::default()
            },
            train: super::super::config::TrainConfig::default(),
            data: toml::Table::new(),
        };
        let path = small_weights(&dir, &small);
        let loaded = load_model(&path).unwrap();
        assert_eq!(loaded.config.model, small.model);

        let mut forged = small.clone();
        forged.model.d_model = 1024;
        forged.model.ffn = 4096;
        let mut store = ParamStore::new();
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
        crate::model::RankFormer::new(&mut store, &small.model, &mut rng);
        save_weights(&path, &store, &forged, &[]).unwrap();
        let Err(error) = load_model(&path) else {
            panic!("weights of a 16-wide model loaded under a 1024-wide config")
        };
        let message = error.to_string();
        assert!(
            message.contains("do not belong together") && message.contains("small.safetensors"),
            "{message}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
