//! `rankformer`: train, evaluate and inspect RankFormer trajectory predictors.

/// `println!` that reports a failed write to standard output (a full disk, a closed pipe) as
/// the command's error instead of panicking: `say!(...)` is `writeln!` to stdout, `?`-ed
/// into the enclosing function's `Result<_, String>`.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout().lock(), $($arg)*)
            .map_err(|e| format!("standard output: {e}"))?
    }};
}

/// A progress line on standard output that the work does not depend on: a failed write is
/// dropped (training goes on; the final [`say!`] reports a standard output that is gone).
macro_rules! progress {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout().lock(), $($arg)*);
    }};
}

mod bench;
mod bench_stream;
mod data;
mod data_args;
mod demo;
mod distributed;
mod eval;
mod explain;
mod export;
mod figures;
mod model_data;
mod plot;
mod predict;
mod report;
mod stream;
mod train;
mod tune_ranker;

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
    /// curved tracks and compare it with constant velocity (a minute's check of the engine).
    Demo(demo::DemoArgs),
    /// Train RankFormer (with no data flags: on the built-in merge-zone simulator, a few
    /// minutes). Writes config.toml, metrics.csv, best.safetensors and last.safetensors.
    Train(train::TrainArgs),
    /// Benchmarks on this machine (`rankformer bench attention`).
    Bench(bench::BenchArgs),
    /// Inspect datasets (`rankformer data stats`).
    Data(data::DataCommand),
    /// Evaluate a trained run or checkpoint (`--run`, `--checkpoint`) or a physics baseline
    /// (`--baseline cv|linear`) on a split's test part, or `--part val|train`.
    Eval(eval::EvalArgs),
    /// Write every target agent's K predicted modes with their probabilities (world
    /// coordinates) to CSV or JSON.
    Predict(predict::PredictArgs),
    /// Draw a window with the impact of each agent on the others in a spatial attention
    /// layer (`I_ij = ||α_ij·v_j||`), as a standalone SVG (and the links as CSV).
    Explain(explain::ExplainArgs),
    /// Write a checkpoint as a model to ship: weights only, half precision unless told, no
    /// paths of the training machine (what `models/` holds).
    Export(export::ExportArgs),
    /// Plot a run's training curves, or a grid of scenes from a predictions file.
    Plot(plot::PlotArgs),
    /// Evaluate a tree of runs made by `scripts/reproduce.sh` and write the results document.
    Report(report::ReportArgs),
    /// Train a finished run's path ranker alone on the frozen proposals of its best
    /// checkpoint, keeping the best epoch on validation (epoch 0, the run's own, included).
    TuneRanker(tune_ranker::TuneRankerArgs),
}

unsafe extern "C" {
    /// mimalloc's option setter (linked in through the `mimalloc` crate).
    fn mi_option_set(option: std::ffi::c_int, value: std::ffi::c_long);
}

/// `mi_option_purge_delay` in mimalloc v3's `mi_option_e` (libmimalloc-sys 0.1.49, pinned in
/// Cargo.lock): milliseconds before freed memory goes back to the OS; -1 never.
const MI_OPTION_PURGE_DELAY: std::ffi::c_int = 15;

fn main() {
    // Every training step frees and re-allocates the same few hundred MB of activations.
    // Returned to the OS, they come back as fresh (transparent huge) pages the kernel must
    // zero: 10–15% of a step in `clear_page_erms` (perf, docs/benchmarks.md). Keep them.
    // SAFETY: sets a plain integer option; called before any other thread exists.
    unsafe { mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
    let cli = Cli::parse();
    // A misspelt kernel choice is an error before any work, not a panic inside a kernel.
    if let Err(message) = nn::attention::kernel_setting() {
        eprintln!("error: {message}");
        std::process::exit(2);
    }
    let result = on_a_pool_worker(move || run(cli));
    if let Err(message) = result {
        eprintln!("error: {message}");
        std::process::exit(2);
    }
}

/// The stack of each rayon worker: a command runs on one (below), so it gets what a main
/// thread usually has (8 MiB) rather than a spawned thread's default of 2 MiB.
const WORKER_STACK_BYTES: usize = 8 << 20;

/// Runs `f` on a worker of rayon's global pool (of `RAYON_NUM_THREADS` threads) and waits
/// for it. Called from the main thread, every parallel loop of the kernels would be handed
/// to the pool and the main thread put to sleep until it is done: a context switch per
/// operation, about 290 a forward of the benchmark batch at one thread (`perf stat`,
/// docs/benchmarks.md, session 25), which a loaded machine turns into milliseconds each.
/// On a worker the loops start where they are called. Which thread runs what never changes
/// a result (the kernels split work independently of the thread count).
fn on_a_pool_worker<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    // Nothing has used rayon yet, so this builds the pool; were it built already, its
    // defaults would serve as well.
    let _ = rayon::ThreadPoolBuilder::new()
        .stack_size(WORKER_STACK_BYTES)
        .build_global();
    rayon::scope(|_| f())
}

/// The command of `cli`, run.
fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::Demo(args) => demo::run(&args),
        Command::Train(args) => train::run(&args),
        Command::Bench(args) => bench::run(&args),
        Command::Data(args) => data::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Predict(args) => predict::run(&args),
        Command::Explain(args) => explain::run(&args),
        Command::Export(args) => export::run(&args),
        Command::Plot(args) => plot::run(&args),
        Command::Report(args) => report::run(&args),
        Command::TuneRanker(args) => tune_ranker::run(&args),
    }
}

#[cfg(test)]
mod tests {
    /// clap's own consistency check of every command (flags, defaults, conflicts). It does
    /// not see two flattened fields with the same id (the simulator's seed once took
    /// `train --seed`'s value): `cli_train.rs` checks that one end to end.
    #[test]
    fn the_command_line_is_well_formed() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }

    /// A command runs on a worker of the global pool, not on the thread that called it (the
    /// test's thread is no worker), and gets its result back.
    #[test]
    fn a_command_runs_on_a_worker_of_the_global_pool() {
        assert_eq!(rayon::current_thread_index(), None);
        let index = super::on_a_pool_worker(rayon::current_thread_index);
        assert!(index.is_some_and(|i| i < rayon::current_num_threads()));
        assert_eq!(super::on_a_pool_worker(|| 6 * 7), 42);
    }
}
