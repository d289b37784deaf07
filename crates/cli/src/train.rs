//! `rankformer train`: the main job.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use rankformer::train::{Collective, Event, RunConfig, RunDir, TrainData, checkpoint, train_on};
use trajdata::eth_ucy::Part;

use trajdata::spec::DataSpec;

/// Options of `rankformer train`.
#[derive(Args)]
pub struct TrainArgs {
    #[command(flatten)]
    data: DataSpec,
    /// TOML file with `[model]`, `[train]` (and `[data]`) tables; flags override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Passes over the training windows (with --max-minutes: an upper bound, default none).
    #[arg(long)]
    epochs: Option<u64>,
    /// Modes K (1: a single-mode model).
    #[arg(long)]
    k: Option<usize>,
    /// Seed of initialisation, shuffling, augmentation and dropout.
    #[arg(long)]
    seed: Option<u64>,
    /// Windows per optimiser step.
    #[arg(long)]
    batch_scenes: Option<usize>,
    /// Fixed shards of each step, each on its own tape, side by side on the threads
    /// (`train.shards`; the numbers depend on it, not on the thread count).
    #[arg(long)]
    shards: Option<usize>,
    /// Peak learning rate.
    #[arg(long)]
    lr: Option<f64>,
    /// Run directory (default `runs/<data>`, numbered if it exists).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in --out from its last checkpoint (exactly: same final numbers as an
    /// uninterrupted run).
    #[arg(long)]
    resume: bool,
    /// Turn every inter-agent path off (ablation): spatial attention in the encoder and the
    /// ranker, and the decoder's neighbour tokens.
    #[arg(long)]
    no_spatial: bool,
    /// The validation figure that picks `best.safetensors`: `top1-ade` (a single
    /// prediction) or `min-ade` (each target's best mode, for best-of-K tables).
    #[arg(long, value_parser = ["top1-ade", "min-ade"])]
    select: Option<String>,
    /// Wall-clock budget: the step count is planned from the speed of the first steps so the
    /// schedules end within it, and the best-on-validation checkpoint is kept.
    #[arg(long)]
    max_minutes: Option<f64>,
    /// Log lines instead of a progress bar.
    #[arg(long)]
    quiet: bool,
    /// Data-parallel training as one rank of an `mpirun` job (needs a build with the `mpi`
    /// feature and an explicit `--out`; docs/distributed.md).
    #[arg(long)]
    distributed: bool,
}

/// Simulated minutes per part when `train` runs with no data flags: 360 windows a part, a
/// 10-epoch run of a few minutes on 2 cores.
const MAIN_JOB_SIM_MINUTES: f64 = 60.0;

/// `runs/<label>`, or `runs/<label>-2`, `-3`, … if taken.
fn default_out(label: &str) -> PathBuf {
    let base = Path::new("runs").join(if label.is_empty() { "run" } else { label });
    if !base.exists() {
        return base;
    }
    (2..)
        .map(|i| PathBuf::from(format!("{}-{i}", base.display())))
        .find(|p| !p.exists())
        .expect("some numbered directory is free")
}

/// The config: the run's own when resuming, else the file or the defaults; then the flags.
fn resolve(args: &TrainArgs, out: &Path) -> Result<(RunConfig, DataSpec), String> {
    // A new run's `--config` file, read once.
    let file = match &args.config {
        Some(path) if !args.resume => Some((
            path,
            std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?,
        )),
        _ => None,
    };
    let config = if args.resume {
        checkpoint::read_config(&RunDir::new(out).last()).map_err(|e| e.to_string())?
    } else if let Some((path, text)) = &file {
        RunConfig::from_toml(text).map_err(|e| format!("{}: {e}", path.display()))?
    } else {
        RunConfig {
            model: Default::default(),
            train: Default::default(),
            data: Default::default(),
        }
    };
    if let Some(path) = args.config.as_ref().filter(|_| args.resume) {
        check_file_agrees(path, &config)?;
    }
    let mut flagged = config.clone();
    let t = &mut flagged.train;
    if let Some(v) = args.epochs {
        t.epochs = v;
    } else if args.max_minutes.is_some() && !args.resume {
        t.epochs = 100_000;
    }
    if let Some(v) = args.seed {
        t.seed = v;
    }
    if let Some(v) = args.batch_scenes {
        t.batch_scenes = v;
    }
    if let Some(v) = args.shards {
        t.shards = v;
    }
    if let Some(v) = args.lr {
        t.lr = v;
    }
    if let Some(v) = args.max_minutes {
        t.max_minutes = Some(v);
    }
    if let Some(v) = args.k {
        flagged.model.k = v;
    }
    if args.no_spatial {
        flagged.model.spatial = false;
        flagged.model.neighbours = 0;
    }
    match args.select.as_deref() {
        Some("min-ade") => t.select = rankformer::train::Selection::MinAde,
        Some(_) => t.select = rankformer::train::Selection::Top1Ade,
        None => {}
    }
    let data = if args.resume && args.data.is_unset() {
        config
            .data
            .clone()
            .try_into()
            .map_err(|e| format!("the run's [data] table: {e}"))?
    } else {
        let mut data = args.data.clone();
        if data.is_unset() {
            data.use_simulator(MAIN_JOB_SIM_MINUTES);
        }
        data
    };
    let cut = data.config()?;
    flagged.model.obs = cut.obs;
    flagged.model.pred = cut.pred;
    flagged.model.dt = data.scene_config()?.dt;
    if let Some((path, text)) = &file {
        check_data_decided(path, text, &config.model, &flagged.model)?;
    }
    flagged.data = toml::Table::try_from(&data).map_err(|e| e.to_string())?;
    if args.resume {
        let diff = config.differences(&flagged);
        if !diff.is_empty() {
            return Err(format!(
                "--resume: the flags contradict the run's config (run ≠ flags): {}",
                diff.join("; ")
            ));
        }
    }
    if flagged.model.k == 0 {
        return Err("--k must be at least 1".into());
    }
    Ok((flagged, data))
}

/// `model.obs`, `model.pred` and `model.dt` come from the data (its protocol and frame
/// rate): a `--config` file that sets one of them to another value is refused, not ignored.
fn check_data_decided(
    path: &Path,
    text: &str,
    file: &rankformer::ModelConfig,
    data: &rankformer::ModelConfig,
) -> Result<(), String> {
    let given: toml::Table = text
        .parse()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let model = given.get("model").and_then(|m| m.as_table());
    let set = |key: &str| model.is_some_and(|m| m.contains_key(key));
    let mut wrong = Vec::new();
    if set("obs") && file.obs != data.obs {
        wrong.push(format!(
            "model.obs = {} but the data observes {} frames",
            file.obs, data.obs
        ));
    }
    if set("pred") && file.pred != data.pred {
        wrong.push(format!(
            "model.pred = {} but the data predicts {} frames",
            file.pred, data.pred
        ));
    }
    if set("dt") && file.dt != data.dt {
        wrong.push(format!(
            "model.dt = {} but the data's frames are {} s apart",
            file.dt, data.dt
        ));
    }
    if wrong.is_empty() {
        return Ok(());
    }
    Err(format!(
        "{}: {}; the data decides these (--obs, --pred, and its frame rate or --step): \
         remove them from the file or make them agree",
        path.display(),
        wrong.join("; ")
    ))
}

/// On resume: every key the `--config` file sets must equal the run's value.
fn check_file_agrees(path: &Path, run: &RunConfig) -> Result<(), String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    // Parse fully first so unknown keys and bad values are reported as usual.
    RunConfig::from_toml(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let given: toml::Table = text
        .parse()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let ours = toml::Table::try_from(run).map_err(|e| e.to_string())?;
    let mut diff = Vec::new();
    for (section, table) in &given {
        let Some(table) = table.as_table() else {
            continue;
        };
        for (key, value) in table {
            let have = ours.get(section).and_then(|t| t.get(key));
            if have != Some(value) {
                let have = have.map_or("(unset)".to_string(), |v| v.to_string());
                diff.push(format!("{section}.{key}: {have} ≠ {value}"));
            }
        }
    }
    if diff.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "--resume: {} contradicts the run's config (run ≠ file): {}",
            path.display(),
            diff.join("; ")
        ))
    }
}

/// Runs `rankformer train`.
pub fn run(args: &TrainArgs) -> Result<(), String> {
    if !args.distributed {
        return run_on(args, &rankformer::train::SingleProcess);
    }
    if args.out.is_none() {
        return Err(
            "--distributed needs --out <run dir> (every rank must name the same one)".into(),
        );
    }
    let group = crate::distributed::join()?;
    match run_on(args, &group) {
        Ok(()) => Ok(()),
        Err(message) => {
            // One rank failing stops the job: the others would wait in the next all-reduce.
            // The line goes out in one write: `eprintln!` writes its pieces one by one, and
            // mpirun's own abort notice landed between them (CI, session 11).
            let line = format!(
                "error: rank {} of {}: {message}\n",
                group.rank(),
                group.size()
            );
            {
                use std::io::Write;
                let mut stderr = std::io::stderr().lock();
                let _ = stderr.write_all(line.as_bytes());
                let _ = stderr.flush();
            }
            group.abort(2)
        }
    }
}

/// The data spec that cuts the training part: the run's own, with `train.min_targets` (when
/// set) as its fewest targets a window. Validation and test windows keep the run's spec.
fn training_spec(data: &DataSpec, train: &rankformer::train::TrainConfig) -> DataSpec {
    let mut spec = data.clone();
    if let Some(n) = train.min_targets {
        spec.min_targets = Some(n);
    }
    spec
}

/// Trains as one member of `group` (one process: [`SingleProcess`]).
fn run_on(args: &TrainArgs, group: &dyn Collective) -> Result<(), String> {
    let out = match &args.out {
        Some(p) => p.clone(),
        None if args.resume => return Err("--resume needs --out <run dir>".into()),
        None => {
            let mut d = args.data.clone();
            if d.is_unset() {
                d.use_simulator(MAIN_JOB_SIM_MINUTES);
            }
            default_out(&d.label())
        }
    };
    let (config, data_args) = resolve(args, &out)?;
    let load = Instant::now();
    let train_spec = training_spec(&data_args, &config.train);
    let mut train = train_spec.windows(Part::Train)?;
    let mut train_reversed = if config.train.reverse_augment > 0.0 {
        train_spec.reversed_windows(Part::Train, &train)?
    } else {
        Vec::new()
    };
    let pace_rates = if config.train.pace_augment > 1.0 {
        trajdata::pace::pace_rates(config.train.pace_augment)
    } else {
        Vec::new()
    };
    let mut train_paced = if pace_rates.is_empty() {
        Vec::new()
    } else {
        train_spec.paced_windows(Part::Train, &train, &pace_rates)?
    };
    let partial = config.train.partial_targets;
    // Partial targets are promoted after the partners are cut (a reversed partner must
    // first match its forward window's whole-future targets), in every variant on its own
    // frames.
    let promoted = (partial > 0).then(|| {
        let every = train
            .iter_mut()
            .chain(train_reversed.iter_mut())
            .chain(train_paced.iter_mut().flatten().flatten());
        trajdata::partial::promote_partial_targets(every, config.model.obs, partial)
    });
    let data = TrainData {
        train,
        train_reversed,
        train_paced,
        val: data_args.windows(Part::Val)?,
        scene: data_args.scene_config()?,
    };
    let name = data_args.label();
    let root = group.is_root();
    let log = |s: String| {
        if root {
            progress!("{s}")
        }
    };
    if let Some(n) = promoted {
        log(format!(
            "partial training targets (at least {partial} future frames): {n} agents promoted"
        ));
    }
    if !data.train_paced.is_empty() {
        let shares: Vec<String> = pace_rates
            .iter()
            .zip(&data.train_paced)
            .map(|(r, p)| {
                let kept = p.iter().filter(|w| w.is_some()).count();
                format!(
                    "×{r:.2} {:.0}%",
                    100.0 * kept as f64 / p.len().max(1) as f64
                )
            })
            .collect();
        log(format!(
            "paced training windows (a draw without one keeps the recorded pace): {}",
            shares.join(", ")
        ));
    }
    log(format!(
        "train on {name}: {} training / {} validation windows (loaded in {:.1} s) → {}",
        data.train.len(),
        data.val.len(),
        load.elapsed().as_secs_f64(),
        out.display()
    ));
    let bar = if args.quiet || !root {
        ProgressBar::hidden()
    } else {
        ProgressBar::new_spinner()
    };
    let style = ProgressStyle::with_template(
        "{elapsed_precise} [{bar:30}] {pos}/{len} steps · {msg} · ETA {eta}",
    )
    .expect("valid template")
    .progress_chars("=> ");
    let mut on_event = |event: Event<'_>| match event {
        Event::Planned {
            total_steps,
            steps_per_epoch,
            seconds_per_step,
        } => {
            bar.set_style(style.clone());
            bar.set_length(total_steps);
            let how = seconds_per_step.map_or(String::new(), |s| {
                format!(" from {:.0} ms a step within the budget", s * 1e3)
            });
            bar.suspend(|| {
                log(format!(
                    "planned {total_steps} steps ({steps_per_epoch} a epoch){how}"
                ))
            });
        }
        Event::Step {
            epoch,
            step,
            loss,
            scenes_per_second,
            ..
        } => {
            bar.set_position(step);
            bar.set_message(format!(
                "epoch {epoch} · loss {loss:.4} · {scenes_per_second:.1} scenes/s"
            ));
        }
        Event::Epoch { record, best } => bar.suspend(|| {
            log(format!(
                "epoch {:>3} step {:>6}  loss {:.4} (traj {:.4}, prob {:.4})  ε {:.3}  lr {:.2e}  \
                 val top-1 ADE/FDE {:.3}/{:.3}  min ADE/FDE {:.3}/{:.3}  {:.0} s{}",
                record.epoch,
                record.step,
                record.loss,
                record.traj_loss,
                record.prob_loss,
                record.eps,
                record.lr,
                record.val_top1_ade,
                record.val_top1_fde,
                record.val_min_ade,
                record.val_min_fde,
                record.seconds,
                if best { "  ← best" } else { "" }
            ))
        }),
        Event::BudgetSpent { step } => bar.suspend(|| {
            log(format!(
                "time budget spent after {step} steps (before the planned count)"
            ))
        }),
    };
    if group.size() > 1 {
        log(format!(
            "distributed: {} ranks × {} threads; each takes a cost-balanced share of every {}-window batch",
            group.size(),
            rayon::current_num_threads(),
            config.train.batch_scenes
        ));
    }
    let summary = train_on(
        &config,
        &data,
        &RunDir::new(&out),
        args.resume,
        &mut on_event,
        group,
    )
    .map_err(|e| e.to_string())?;
    bar.finish_and_clear();
    let dir = RunDir::new(&out);
    match summary.best {
        Some((ade, epoch)) => log(format!(
            "done: {} steps in {:.0} s; best validation {} {ade:.3} at epoch {epoch} → {}",
            summary.steps,
            summary.seconds,
            config.train.select.name(),
            dir.best().display()
        )),
        None => log(format!("done: {} steps", summary.steps)),
    }
    let resources = serde_json::json!({
        "steps": summary.steps,
        "seconds": summary.seconds,
        "threads": rayon::current_num_threads(),
        "ranks": group.size(),
        "peak_rss_mib": rankformer::peak_memory::peak_rss_mib(),
        "session_steps": summary.session_steps,
        "step_seconds": summary.step_seconds,
        "allreduce_seconds": summary.reduce_seconds,
    });
    if root {
        let path = out.join("resources.json");
        nn::fs::atomic_write(&path, resources.to_string().as_bytes())
            .map_err(|e| format!("{}: {e}", path.display()))?;
    }
    log(format!("evaluate: rankformer eval --run {}", out.display()));
    Ok(())
}
