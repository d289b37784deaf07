//! `rankformer`: train, evaluate and inspect RankFormer trajectory predictors.

mod bench;
mod data;
mod demo;
mod train;

use clap::{Parser, Subcommand};

/// mimalloc keeps freed pages for reuse: glibc returns large blocks to the OS and pays page
/// faults on every step (measured: 2–3× slower backward passes; docs/benchmarks.md).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// RankFormer: multi-agent, multimodal trajectory prediction on a from-scratch autograd engine.
#[derive(Parser)]
#[command(name = "rankformer", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train a small MLP trajectory extrapolator with the autograd engine on seeded synthetic
    /// curved tracks and compare it with constant velocity (the main job until the RankFormer
    /// model lands).
    Demo(demo::DemoArgs),
    /// Train RankFormer (with no data flags: on the built-in merge-zone simulator, a few
    /// minutes). Writes config.toml, metrics.csv, best.safetensors and last.safetensors.
    Train(train::TrainArgs),
    /// Benchmarks on this machine (`rankformer bench attention`).
    Bench(bench::BenchArgs),
    /// Inspect datasets (`rankformer data stats`).
    Data(data::DataCommand),
    /// Evaluate on a split's test part (`--baseline cv|linear` until the model lands).
    Eval(data::EvalArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => demo::run(&args),
        Command::Train(args) => train::run(&args),
        Command::Bench(args) => bench::run(&args),
        Command::Data(args) => data::run(&args),
        Command::Eval(args) => data::eval(&args),
    };
    if let Err(message) = result {
        eprintln!("error: {message}");
        std::process::exit(2);
    }
}
