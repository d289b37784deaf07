//! `rankformer bench ...`: benchmarks users can run on their own machine.

use clap::{Args, Subcommand, ValueEnum};
use nn::AttentionKernel;
use nn::bench::{ATTENTION_SHAPES, MachineFloors, Pass, bench_attention};

/// Options of `rankformer bench`.
#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    target: BenchTarget,
}

#[derive(Subcommand)]
enum BenchTarget {
    /// The attention core (no projections) at the model's shapes, forward and
    /// forward+backward, f32, on the rayon pool (`RAYON_NUM_THREADS`).
    Attention(AttentionArgs),
    /// One RankFormer training step (forward, backward, clipping, AdamW) and one inference
    /// forward on a fixed batch of 8 zara1 training windows, reference config.
    Train(Box<TrainBenchArgs>),
    /// One streamed prediction per frame (`predict --stream`) for a scene of N walkers:
    /// the per-frame latency.
    Stream(crate::bench_stream::StreamBenchArgs),
}

#[derive(Args)]
struct TrainBenchArgs {
    #[command(flatten)]
    data: trajdata::spec::DataSpec,
    /// Output format (JSON: `train_step_ms`, `inference_ms`, `scenes`, `agents`, `targets`, …).
    #[arg(long, value_enum, default_value_t = Format::Table)]
    format: Format,
    /// Timed repetitions (the median is reported).
    #[arg(long, default_value_t = 20)]
    reps: usize,
    /// Windows in the batch.
    #[arg(long, default_value_t = 8)]
    scenes: usize,
    /// Shards of the timed step (`train.shards`; default: training's default).
    #[arg(long)]
    shards: Option<usize>,
}

/// Output format.
#[derive(Clone, Copy, ValueEnum)]
enum Format {
    Table,
    Json,
}

#[derive(Args)]
struct AttentionArgs {
    /// Output format: a table for people, JSON (one record per shape and pass) for machines.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    format: Format,
    /// Timed repetitions per measurement (the median is reported).
    #[arg(long, default_value_t = 50)]
    reps: usize,
    /// Only these shapes (default: all of temporal, decoder, spatial, long).
    #[arg(long, value_delimiter = ',')]
    shape: Vec<String>,
    /// Attention implementation.
    #[arg(long, value_enum, default_value_t = KernelArg::Fused)]
    kernel: KernelArg,
}

#[derive(Clone, Copy, ValueEnum)]
enum KernelArg {
    Fused,
    Composed,
}

/// Runs the chosen benchmark and prints its report.
pub fn run(args: &BenchArgs) -> Result<(), String> {
    match &args.target {
        BenchTarget::Attention(a) => attention(a),
        BenchTarget::Train(a) => train(a),
        BenchTarget::Stream(a) => crate::bench_stream::run(a),
    }
}

fn attention(args: &AttentionArgs) -> Result<(), String> {
    if args.reps == 0 {
        return Err("--reps must be positive".into());
    }
    let kernel = match args.kernel {
        KernelArg::Fused => AttentionKernel::Fused,
        KernelArg::Composed => AttentionKernel::Composed,
    };
    if let Some(bad) = args
        .shape
        .iter()
        .find(|s| !ATTENTION_SHAPES.iter().any(|a| a.name == s.as_str()))
    {
        return Err(format!(
            "unknown shape `{bad}` (known: temporal, decoder, spatial, long)"
        ));
    }
    let floors = MachineFloors::measure();
    let mut records = Vec::new();
    let wanted = ATTENTION_SHAPES
        .iter()
        .filter(|s| args.shape.is_empty() || args.shape.iter().any(|w| w == s.name));
    for shape in wanted {
        for pass in [Pass::Forward, Pass::ForwardBackward] {
            records.push(bench_attention(shape, pass, kernel, args.reps, &floors));
        }
    }
    match args.format {
        Format::Json => {
            let text = serde_json::to_string_pretty(&records).map_err(|e| e.to_string())?;
            say!("{text}");
        }
        Format::Table => {
            say!(
                "threads {}, measured bandwidth {:.1} GB/s, GEMM {:.1} GFLOP/s, kernels {}",
                rayon_threads(),
                floors.bandwidth_gbs,
                floors.gemm_gflops,
                nn::attention::kernel_description()
            );
            say!(
                "{:<9} {:<17} {:>11} {:>8} {:>12} {:>13} {:>9}",
                "shape",
                "pass",
                "median µs",
                "GFLOP/s",
                "mem floor µs",
                "flop floor µs",
                "× floor"
            );
            for r in &records {
                let floor = r.memory_floor_us.max(r.compute_floor_us);
                say!(
                    "{:<9} {:<17} {:>11.1} {:>8.2} {:>12.1} {:>13.1} {:>9.1}",
                    r.shape,
                    r.pass,
                    r.median_us,
                    r.gflops,
                    r.memory_floor_us,
                    r.compute_floor_us,
                    r.median_us / floor
                );
            }
        }
    }
    Ok(())
}

fn train(args: &TrainBenchArgs) -> Result<(), String> {
    if args.reps == 0 || args.scenes == 0 || args.shards == Some(0) {
        return Err("--reps, --scenes and --shards must be positive".into());
    }
    let mut data = args.data.clone();
    data.default_split("zara1");
    // The reference batch is drawn from windows with at least one target (train.py's default).
    data.default_min_targets(1);
    let windows = data.windows(trajdata::eth_ucy::Part::Train)?;
    if windows.is_empty() {
        return Err("the training part has no window".into());
    }
    let cut = data.config()?;
    let config = rankformer::ModelConfig {
        obs: cut.obs,
        pred: cut.pred,
        dt: data.scene_config()?.dt,
        // The paper's model: the work PyTorch's model.py does.
        ..rankformer::ModelConfig::paper()
    };
    let scene_config = data.scene_config()?;
    let b = rankformer::bench::bench_batch(&windows, args.scenes, &scene_config);
    // The step as training runs it: the batch cut into `train.shards` (default) shards.
    let shards = rankformer::bench::bench_shards(
        &windows,
        args.scenes,
        &scene_config,
        &config,
        args.shards
            .unwrap_or(rankformer::train::TrainConfig::default().shards),
    );
    let r = rankformer::bench::bench_train(&config, &b, &shards, args.reps);
    match args.format {
        Format::Json => say!("{}", serde_json::to_string(&r).map_err(|e| e.to_string())?),
        Format::Table => {
            say!(
                "bench batch: {} scenes, N_max={}, agents={}, targets={}, padded slots={}, \
                 {} threads, median of {}, kernels {}",
                r.scenes,
                r.padded_slots / r.scenes.max(1),
                r.agents,
                r.targets,
                r.padded_slots,
                r.threads,
                r.reps,
                r.kernels
            );
            say!(
                "  train step  {:>8.2} ms (decoding targets)   {:>8.2} ms (decoding all agents), {} shards",
                r.train_step_ms,
                r.train_step_all_agents_ms,
                r.shards
            );
            say!(
                "  train step  {:>8.2} ms (decoding targets, one tape)",
                r.train_step_one_tape_ms
            );
            say!(
                "  inference   {:>8.2} ms (decoding all agents) {:>8.2} ms (decoding targets)",
                r.inference_ms,
                r.inference_targets_ms
            );
            say!(
                "  inference   {:>8.2} ms (decoding all agents, {} shards side by side)",
                r.inference_sharded_ms,
                r.shards
            );
            let mib = |v: Option<f64>| v.map_or("n/a".to_string(), |m| format!("{m:.0} MiB"));
            say!(
                "  peak memory {} (step), {} (step decoding all agents), {} (one-tape step), \
                 {} (inference)",
                mib(r.train_step_peak_mib),
                mib(r.train_step_all_agents_peak_mib),
                mib(r.train_step_one_tape_peak_mib),
                mib(r.inference_peak_mib)
            );
        }
    }
    Ok(())
}

fn rayon_threads() -> usize {
    std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(
            std::env::var("RAYON_NUM_THREADS")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(usize::MAX),
        )
}
