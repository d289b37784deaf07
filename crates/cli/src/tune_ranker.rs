//! `rankformer tune-ranker`: trains a finished run's path ranker alone, on the frozen
//! proposals of its best checkpoint (`rankformer::train::tune_ranker`).

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::{Args, ValueEnum};
use rankformer::train::checkpoint::save_weights;
use rankformer::train::{
    RankerSelect, RankerTuneConfig, RankerTuneEpoch, RunDir, TrainData, tune_ranker,
};
use trajdata::eth_ucy::Part;

use crate::model_data::load;
use trajdata::spec::DataSpec;

/// Options of `rankformer tune-ranker`.
#[derive(Args)]
pub struct TuneRankerArgs {
    /// The run directory: its best checkpoint is the starting point, its data is read.
    #[arg(long)]
    run: PathBuf,
    /// Passes over the training windows.
    #[arg(long, default_value_t = 2)]
    epochs: u64,
    /// Peak learning rate of the ranker.
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// Seed of the batch order.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// What the best epoch on validation is chosen by.
    #[arg(long, value_enum, default_value_t = SelectArg::Top1Ade)]
    select: SelectArg,
    /// The tuned checkpoint to write (default `<run>/ranker_tuned.safetensors`); the epochs'
    /// table goes beside it as `<name>.csv`.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// `--select`.
#[derive(Clone, Copy, ValueEnum)]
enum SelectArg {
    /// Top-1 ADE (the mode the ranker puts first).
    Top1Ade,
    /// −ln π of each target's min-ADE mode (the probabilities themselves).
    RankerNll,
}

/// Runs `tune-ranker`.
pub fn run(args: &TuneRankerArgs) -> Result<(), String> {
    let tune = RankerTuneConfig {
        epochs: args.epochs,
        lr: args.lr,
        seed: args.seed,
        select: match args.select {
            SelectArg::Top1Ade => RankerSelect::Top1Ade,
            SelectArg::RankerNll => RankerSelect::RankerNll,
        },
    };
    tune.validate()?;
    let dir = RunDir::new(&args.run);
    let source = load(&dir.best(), &DataSpec::default(), true)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| dir.root().join("ranker_tuned.safetensors"));
    let data = TrainData {
        train: source.data.windows(Part::Train)?,
        // The ranker's tuning does not play windows backwards.
        train_reversed: Vec::new(),
        train_paced: Vec::new(),
        val: source.data.windows(Part::Val)?,
        scene: source.scene,
    };
    say!(
        "tune the ranker of {} on {}: {} training / {} validation windows, {} epochs, lr {:e}",
        source.checkpoint.display(),
        source.data.label(),
        data.train.len(),
        data.val.len(),
        tune.epochs,
        tune.lr
    );
    let config = &source.loaded.config;
    let mut print = |e: &RankerTuneEpoch| {
        progress!(
            "epoch {:>3}  L_prob {}  val top-1 ADE/FDE {:.3}/{:.3}  min ADE/FDE {:.3}/{:.3}  \
             hit rate {:.1}%  −ln π(best) {:.3}  mode share {:.1}%  {:.0} s",
            e.epoch,
            e.prob_loss.map_or("  —   ".into(), |l| format!("{l:.4}")),
            e.val.top1_ade,
            e.val.top1_fde,
            e.val.min_ade,
            e.val.min_fde,
            100.0 * e.val.top1_hit_rate,
            e.val.ranker_nll,
            100.0 * e.val.top1_mode_share,
            e.seconds
        )
    };
    let tuned = tune_ranker(config, &source.loaded.store, &data, &tune, &mut print)
        .map_err(|e| format!("{}: {e}", args.run.display()))?;
    let provenance = serde_json::json!({
        "from": source.checkpoint.display().to_string(),
        "epochs": tune.epochs,
        "lr": tune.lr,
        "seed": tune.seed,
        "select": format!("{:?}", tune.select),
        "best_epoch": tuned.best_epoch,
        "steps": tuned.steps,
    })
    .to_string();
    save_weights(&out, &tuned.store, config, &[("ranker_tuned", provenance)])
        .map_err(|e| e.to_string())?;
    let table = out.with_extension("csv");
    nn::fs::atomic_write(&table, epochs_csv(&tuned.epochs).as_bytes())
        .map_err(|e| format!("{}: {e}", table.display()))?;
    say!(
        "best validation {} at epoch {} (0: the run's own ranker) → {}",
        match tune.select {
            RankerSelect::Top1Ade => "top-1 ADE",
            RankerSelect::RankerNll => "−ln π(best mode)",
        },
        tuned.best_epoch,
        out.display()
    );
    say!("evaluate: rankformer eval --checkpoint {}", out.display());
    Ok(())
}

/// The epochs as CSV: `epoch,prob_loss,val_top1_ade,val_top1_fde,val_min_ade,val_min_fde,
/// val_hit_rate,val_ranker_nll,val_top1_mode_share,seconds` (`prob_loss` empty for epoch 0).
fn epochs_csv(epochs: &[RankerTuneEpoch]) -> String {
    let mut s = String::from(
        "epoch,prob_loss,val_top1_ade,val_top1_fde,val_min_ade,val_min_fde,val_hit_rate,val_ranker_nll,val_top1_mode_share,seconds\n",
    );
    for e in epochs {
        let _ = writeln!(
            s,
            "{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.1}",
            e.epoch,
            e.prob_loss.map_or(String::new(), |l| format!("{l:.6}")),
            e.val.top1_ade,
            e.val.top1_fde,
            e.val.min_ade,
            e.val.min_fde,
            e.val.top1_hit_rate,
            e.val.ranker_nll,
            e.val.top1_mode_share,
            e.seconds
        );
    }
    s
}
