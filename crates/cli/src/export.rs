//! `rankformer export`: a trained checkpoint as a model to ship or hand on: weights only,
//! half precision unless told, the config in the metadata without the paths of the machine
//! it trained on.

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use nn::weights::Stored;
use rankformer::train::checkpoint::{load_model, save_weights_as};

/// Options of `rankformer export`.
#[derive(Args)]
pub struct ExportArgs {
    #[command(flatten)]
    source: crate::model_data::ModelSource,
    /// The file to write (atomically; a link is followed, a device or directory refused).
    #[arg(long)]
    out: PathBuf,
    /// How the weights are stored: `f16` halves the file (what `models/` ships; the change
    /// to the metrics is stated in `models/README.md`), `f32` keeps them exactly.
    #[arg(long, value_enum, default_value_t = Precision::F16)]
    precision: Precision,
    /// A line of provenance kept in the file's metadata (`rankformer.note`), e.g. the command
    /// that trained it.
    #[arg(long)]
    note: Option<String>,
}

/// Storage precision of `export`.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
enum Precision {
    /// IEEE half precision.
    F16,
    /// IEEE single precision.
    F32,
}

/// The `[data]` keys that name files of the training machine: dropped on export, so that the
/// model reads `--data` or `$RANKFORMER_DATA` wherever it runs.
const MACHINE_KEYS: [&str; 2] = ["data", "cache"];

/// Runs `rankformer export`.
pub fn run(args: &ExportArgs) -> Result<(), String> {
    let from = args.source.checkpoint_path()?;
    let loaded = load_model(&from).map_err(|e| e.to_string())?;
    let mut config = loaded.config;
    for key in MACHINE_KEYS {
        config.data.remove(key);
    }
    let stored = match args.precision {
        Precision::F16 => Stored::F16,
        Precision::F32 => Stored::F32,
    };
    let mut extra = Vec::new();
    if let Some(note) = &args.note {
        extra.push(("rankformer.note", note.clone()));
    }
    save_weights_as(&args.out, &loaded.store, &config, &extra, stored)
        .map_err(|e| e.to_string())?;
    let bytes = std::fs::metadata(&args.out)
        .map_err(|e| format!("{}: {e}", args.out.display()))?
        .len();
    eprintln!(
        "{} → {} ({} weights, {:?}, {:.2} MB)",
        from.display(),
        args.out.display(),
        loaded.store.iter().map(|p| p.value.numel()).sum::<usize>(),
        args.precision,
        bytes as f64 / 1e6
    );
    Ok(())
}
