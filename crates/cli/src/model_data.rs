//! A checkpoint and the data it runs on: shared by `eval`, `predict` and `explain`.

use std::path::{Path, PathBuf};

use rankformer::train::checkpoint::{LoadedModel, load_model};
use trajdata::scene::SceneConfig;
use trajdata::window::WindowConfig;

use crate::data_args::PartArg;
use trajdata::spec::{DataSpec, Dataset};

/// A loaded model with the data settings that fit it.
pub struct ModelOnData {
    /// The checkpoint file.
    pub checkpoint: PathBuf,
    /// Model, weights and the run's resolved config.
    pub loaded: LoadedModel,
    /// The data flags in force: the command line's, or the run's own when none were given.
    pub data: DataSpec,
    /// How windows are cut.
    pub windows: WindowConfig,
    /// How states are computed.
    pub scene: SceneConfig,
}

impl ModelOnData {
    /// Switches mirror averaging on or off for this model's predictions (the `--mirror-average`
    /// flag of `eval`), whatever its checkpoint's config says.
    pub fn set_mirror_average(&mut self, on: bool) {
        self.loaded.model.set_mirror_average(on);
        self.loaded.config.model.mirror_average = on;
    }

    /// Refuses `windows` when one batch of the run's `eval_batch_scenes` would not fit in
    /// memory ([`rankformer::memory`]).
    ///
    /// # Errors
    /// The message naming the fields and the memory.
    pub fn check_memory(&self, windows: &[trajdata::window::Window]) -> Result<(), String> {
        rankformer::memory::check_prediction(
            &self.loaded.config.model,
            windows,
            self.loaded.config.train.eval_batch_scenes,
        )
        .map_err(|e| format!("{}: {e}", self.checkpoint.display()))
    }

    /// The model's metrics on `windows`, in batches of the run's `eval_batch_scenes`.
    pub fn evaluate(&self, windows: &[trajdata::window::Window]) -> trajdata::metrics::Metrics {
        rankformer::predict::evaluate(
            &self.loaded.model,
            &self.loaded.store,
            windows,
            &self.scene,
            self.loaded.config.train.eval_batch_scenes,
        )
    }
}

/// The model a command runs and the part of the split it reads: the flags `predict` and
/// `explain` share.
#[derive(clap::Args)]
pub struct ModelSource {
    /// A shipped model by name (`eth`, `hotel`, `univ`, `zara1`, `zara2`, `sim`: see
    /// `models/README.md`), or a checkpoint's path.
    #[arg(long, conflicts_with_all = ["checkpoint", "run"])]
    pub model: Option<String>,
    /// The checkpoint to run (its config comes from the file's metadata).
    #[arg(long, conflicts_with = "run")]
    pub checkpoint: Option<PathBuf>,
    /// A run directory: its best checkpoint and, unless data flags are given, its data.
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Which part of the split to read.
    #[arg(long, value_enum, default_value_t = PartArg::Test)]
    pub part: PartArg,
}

impl ModelSource {
    /// Loads the named checkpoint with the data that fits it (see [`load`]).
    pub fn load(&self, flags: &DataSpec) -> Result<ModelOnData, String> {
        load(&self.checkpoint_path()?, flags, self.run.is_some())
    }

    /// The checkpoint named: `--model`, `--checkpoint`, or the best of `--run`.
    pub fn checkpoint_path(&self) -> Result<PathBuf, String> {
        match (
            model_or_checkpoint(self.model.as_deref(), self.checkpoint.as_ref())?,
            &self.run,
        ) {
            (Some(file), _) => Ok(file),
            (None, Some(r)) => Ok(rankformer::train::RunDir::new(r).best()),
            (None, None) => Err("pass --model <name>, --checkpoint <file> or --run <dir>".into()),
        }
    }
}

/// The file of `--model <name|path>` ([`rankformer::shipped::resolve`]).
pub fn shipped_model(model: &str) -> Result<PathBuf, String> {
    rankformer::shipped::resolve(model).map_err(|e| e.to_string())
}

/// The checkpoint of a command's `--model` or `--checkpoint` flag (clap makes them
/// exclusive), if either is given.
pub fn model_or_checkpoint(
    model: Option<&str>,
    checkpoint: Option<&PathBuf>,
) -> Result<Option<PathBuf>, String> {
    match model {
        Some(m) => shipped_model(m).map(Some),
        None => Ok(checkpoint.cloned()),
    }
}

/// The data flags with, for ETH/UCY flags that name no split, the split the model was
/// trained for (so `--model zara1 --data <root>` reads zara1's test part).
fn with_model_split(flags: &DataSpec, trained_on: Option<&DataSpec>) -> DataSpec {
    let mut flags = flags.clone();
    if let Some(own) = trained_on
        && flags.dataset == Dataset::EthUcy
        && own.dataset == Dataset::EthUcy
        && flags.split.is_none()
        && let Some(split) = &own.split
    {
        flags.set_split(split);
    }
    flags
}

/// Loads `ckpt` and resolves the data: the flags when any are given (ETH/UCY flags without
/// `--split` take the split the model trained on), else the `[data]` table the run trained on (required unless `data_from_run`, which allows none: the
/// flags' defaults then apply). Checks that the model's frame counts fit the data's.
pub fn load(ckpt: &Path, flags: &DataSpec, data_from_run: bool) -> Result<ModelOnData, String> {
    let loaded = load_model(ckpt).map_err(|e| e.to_string())?;
    let trained_on: Option<DataSpec> = loaded.config.data.clone().try_into().ok();
    let data: DataSpec = if flags.is_unset() {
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
        with_model_split(flags, trained_on.as_ref())
    };
    let windows = data.config()?;
    let scene = data.scene_config()?;
    let m = &loaded.config.model;
    if (m.obs, m.pred) != (windows.obs, windows.pred) {
        return Err(format!(
            "{}: the model observes {} and predicts {} frames, the data has {} + {}",
            ckpt.display(),
            m.obs,
            m.pred,
            windows.obs,
            windows.pred
        ));
    }
    Ok(ModelOnData {
        checkpoint: ckpt.to_path_buf(),
        loaded,
        data,
        windows,
        scene,
    })
}
