//! `rankformer bench stream`: the latency of one streamed prediction per frame (what
//! `predict --stream` does after each completed frame) for a scene of N walkers.

use std::time::Instant;

use clap::Args;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rankformer::predictor::{Observation, Predictor};
use rankformer::train::RunConfig;

/// Options of `rankformer bench stream`.
#[derive(Args)]
pub struct StreamBenchArgs {
    /// The checkpoint to time (default: the pedestrian model of `scripts/eth_ucy.toml`,
    /// seeded weights: the time of a forward does not depend on the weights' values).
    #[arg(long)]
    checkpoint: Option<std::path::PathBuf>,
    /// A shipped model by name (see `models/README.md`) or a checkpoint's path, instead of
    /// `--checkpoint`.
    #[arg(long, conflicts_with = "checkpoint")]
    model: Option<String>,
    /// Walkers in the scene, all present in every frame.
    #[arg(long, default_value_t = 20)]
    agents: usize,
    /// Frames streamed (the first `T_hist − 1`, while the window fills, are not timed).
    #[arg(long, default_value_t = 200)]
    frames: usize,
    /// Modes `K` of the default model.
    #[arg(long, default_value_t = 6)]
    k: usize,
}

/// The pedestrian model (`scripts/eth_ucy.toml`'s `[model]`) with seeded weights.
fn default_predictor(k: usize) -> Result<Predictor, String> {
    let mut config = RunConfig::from_toml("[model]\nneighbours = 8\n")?;
    config.model.k = k;
    config.model.validate()?;
    let mut store = nn::ParamStore::new();
    let model =
        rankformer::RankFormer::new(&mut store, &config.model, &mut ChaCha8Rng::seed_from_u64(0));
    Ok(Predictor::new(model, store, &config))
}

/// Runs the benchmark and prints the per-frame latency (median, p99, max).
pub fn run(args: &StreamBenchArgs) -> Result<(), String> {
    if args.agents == 0 {
        return Err("--agents must be positive".into());
    }
    let named =
        crate::model_data::model_or_checkpoint(args.model.as_deref(), args.checkpoint.as_ref())?;
    let predictor = match named {
        Some(p) => Predictor::load(&p).map_err(|e| e.to_string())?,
        None => default_predictor(args.k)?,
    }
    .with_frame_step(10);
    let obs = predictor.observed_frames();
    if args.frames < obs + 10 {
        return Err(format!("--frames must be at least {}", obs + 10));
    }
    // Walkers crossing a 20 m square at 0.5–1.5 m/s with a little wander, 0.4 s a frame.
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut walkers: Vec<[f64; 4]> = (0..args.agents)
        .map(|_| {
            let (h, s) = (
                rng.random_range(0.0..std::f64::consts::TAU),
                rng.random_range(0.5..1.5),
            );
            [
                rng.random_range(0.0..20.0),
                rng.random_range(0.0..20.0),
                h,
                s,
            ]
        })
        .collect();
    let mut rows: Vec<Observation> = Vec::new();
    let mut latencies = Vec::with_capacity(args.frames);
    for f in 0..args.frames as i64 {
        for (id, w) in walkers.iter_mut().enumerate() {
            w[2] += rng.random_range(-0.1..0.1);
            w[0] += w[3] * 0.4 * w[2].cos();
            w[1] += w[3] * 0.4 * w[2].sin();
            rows.push(Observation {
                agent: id as i64,
                frame: 10 * f,
                x: w[0],
                y: w[1],
            });
        }
        // The stream's bounded window: the last T_hist frames.
        let first = 10 * (f - obs as i64 + 1);
        rows.retain(|o| o.frame >= first);
        let started = Instant::now();
        let out = predictor
            .predict(&rows)
            .map_err(|e| format!("frame {}: {e}", 10 * f))?
            .agents
            .len();
        let seconds = started.elapsed().as_secs_f64();
        if f as usize >= obs - 1 {
            if out != args.agents {
                return Err(format!(
                    "frame {}: {out} agents predicted of {}",
                    10 * f,
                    args.agents
                ));
            }
            latencies.push(seconds * 1e3);
        }
    }
    latencies.sort_by(f64::total_cmp);
    let at = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize];
    say!(
        "stream: {} agents, K = {}, {} timed frames, {} rayon thread(s): per frame median {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        args.agents,
        predictor.modes(),
        latencies.len(),
        rayon::current_num_threads(),
        at(0.5),
        at(0.99),
        at(1.0)
    );
    Ok(())
}
