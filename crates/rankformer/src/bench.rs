//! The training-step and inference benchmark on one fixed batch (`rankformer bench train`).

use std::time::Instant;

use autograd::Tape;
use nn::optim::{AdamW, AdamWConfig, clip_grad_norm};
use nn::{Mode, ParamStore};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use trajdata::batch::{Batch, batch};
use trajdata::scene::{SceneConfig, scene};
use trajdata::window::Window;

use crate::config::ModelConfig;
use crate::input::{Decode, ModelInput};
use crate::model::RankFormer;
use crate::peak_memory::peak_of;
use crate::train::TrainConfig;
use crate::train::balance::{WindowSize, padded_shards};
use crate::train::pass::{Descend, LossSpec, forward_backward};
use crate::train::shard_pools::{ShardPools, ShardResult};

/// Windows of the built-in simulator (5 s observed, 5 s predicted, 0.5 s steps), the paper's
/// model and the scene settings that read them: the benchmark batch's source where no
/// dataset is at hand.
pub fn simulator_windows() -> (Vec<Window>, ModelConfig, SceneConfig) {
    use trajdata::simulator::{MergeConfig, simulate, to_recording};
    use trajdata::window::{WindowConfig, windows};
    let rec = to_recording(&simulate(&MergeConfig::default()), 0.5, "merge.csv");
    let cut = WindowConfig::vehicle_chunks(5.0, 5.0, 0.5);
    let w = windows(&[rec], &cut).expect("the simulator's windows fit its own cut");
    let scene = SceneConfig {
        obs: cut.obs,
        dt: 0.5,
        ..SceneConfig::default()
    };
    let config = ModelConfig {
        obs: cut.obs,
        pred: cut.pred,
        dt: 0.5,
        ..ModelConfig::paper()
    };
    (w, config, scene)
}

/// The benchmark's windows: `n` evenly spaced (indices `j·⌊len/n⌋`) in the file-sorted list
/// of windows with at least one fully observed agent.
fn bench_windows(windows: &[Window], n: usize) -> Vec<&Window> {
    let eligible: Vec<&Window> = windows
        .iter()
        .filter(|w| w.targets().next().is_some())
        .collect();
    let step = (eligible.len() / n).max(1);
    (0..n.min(eligible.len()))
        .map(|j| eligible[j * step])
        .collect()
}

/// The windows `chosen` as one batch, unrotated, uncapped.
fn batch_of(chosen: &[&Window], scene_config: &SceneConfig) -> Batch {
    let scenes: Vec<_> = chosen.iter().map(|w| scene(w, scene_config, 0.0)).collect();
    let refs: Vec<_> = scenes.iter().collect();
    batch(&refs, None)
}

/// The benchmark batch: `n` windows evenly spaced (indices `j·⌊len/n⌋`) in the file-sorted
/// list of windows with at least one fully observed agent, unrotated, uncapped — the batch
/// `../shared/bench/torch_ref/train.py --bench-steps` builds.
pub fn bench_batch(windows: &[Window], n: usize, scene_config: &SceneConfig) -> Batch {
    batch_of(&bench_windows(windows, n), scene_config)
}

/// The same windows as [`bench_batch`] cut into `shards` batches as a training step cuts its
/// batch (`train.shards`: even estimated times, padding counted,
/// [`crate::train::balance::padded_shards`]), each
/// window in batch order within its shard.
pub fn bench_shards(
    windows: &[Window],
    n: usize,
    scene_config: &SceneConfig,
    config: &ModelConfig,
    shards: usize,
) -> Vec<Batch> {
    let chosen = bench_windows(windows, n);
    let sizes: Vec<WindowSize> = chosen.iter().map(|w| WindowSize::of(w, None)).collect();
    let count = shards.clamp(1, chosen.len().max(1));
    let shard_of = padded_shards(&sizes, count, config);
    (0..count)
        .map(|s| {
            chosen
                .iter()
                .zip(&shard_of)
                .filter(|&(_, &r)| r == s)
                .map(|(w, _)| *w)
                .collect::<Vec<&Window>>()
        })
        .filter(|mine| !mine.is_empty())
        .map(|mine| batch_of(&mine, scene_config))
        .collect()
}

/// Timings of one configuration on one batch (medians over the timed repetitions).
#[derive(Clone, Debug, Serialize)]
pub struct TrainBench {
    /// Which implementation (`rankformer-rs`).
    pub r#impl: String,
    /// rayon threads.
    pub threads: usize,
    /// The attention kernel path this machine ran (`nn::attention::kernel_description`).
    pub kernels: String,
    /// Windows in the batch.
    pub scenes: usize,
    /// Real agents in the batch.
    pub agents: usize,
    /// Target agents in the batch.
    pub targets: usize,
    /// Agent slots after padding (`scenes × N_max`).
    pub padded_slots: usize,
    /// Shards of the training step (`train.shards`' default: each its own tape, side by
    /// side on the rayon workers, as training runs it).
    pub shards: usize,
    /// Forward, backward, clipping and AdamW, decoding the targets only (what training
    /// does), ms.
    pub train_step_ms: f64,
    /// The same step on one tape over the whole batch (the kernels' own parallelism only;
    /// what `train_step_ms` measured before the step was sharded), ms.
    pub train_step_one_tape_ms: f64,
    /// The same decoding every real agent (the PyTorch reference's work), ms.
    pub train_step_all_agents_ms: f64,
    /// Inference forward decoding every real agent (the reference's work), ms.
    pub inference_ms: f64,
    /// Inference forward decoding the targets only (what evaluation does), ms.
    pub inference_targets_ms: f64,
    /// Inference decoding every real agent with the batch in the step's shards, one
    /// forward each side by side (as evaluation runs its batches side by side), ms.
    pub inference_sharded_ms: f64,
    /// Peak resident memory of the process while it timed `train_step_ms` (the peak reset
    /// just before; the process's own data and model included), MiB; `None` off Linux.
    pub train_step_peak_mib: Option<f64>,
    /// The same while it timed `train_step_one_tape_ms`, MiB.
    pub train_step_one_tape_peak_mib: Option<f64>,
    /// The same while it timed `train_step_all_agents_ms`, MiB.
    pub train_step_all_agents_peak_mib: Option<f64>,
    /// The same while it timed `inference_ms`, MiB.
    pub inference_peak_mib: Option<f64>,
    /// Timed repetitions per figure.
    pub reps: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time_ms(reps: usize, warm: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..warm {
        f();
    }
    median(
        (0..reps)
            .map(|_| {
                let t0 = Instant::now();
                f();
                t0.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    )
}

/// A model, its optimiser and one batch, ready to be stepped (for `bench train` and
/// `benches/train.rs`).
pub struct TrainBencher {
    model: RankFormer,
    store: ParamStore<f32>,
    optimizer: AdamW,
    targets_only: ModelInput<f32>,
    all: ModelInput<f32>,
    /// The batch's shards (decoding targets, decoding all), when the step is sharded.
    shards: Vec<(ModelInput<f32>, ModelInput<f32>)>,
    /// Each shard's estimated work (its agent slots and decoded targets): the order in which
    /// the workers take them.
    shard_costs: Vec<u64>,
    pools: ShardPools,
}

impl TrainBencher {
    /// The reference-initialised model `config` and the batch `b`.
    pub fn new(config: &ModelConfig, b: &Batch) -> Self {
        let mut store = ParamStore::<f32>::new();
        let model = RankFormer::new(&mut store, config, &mut ChaCha8Rng::seed_from_u64(0));
        let optimizer = AdamW::new(
            AdamWConfig {
                weight_decay: TrainConfig::default().weight_decay,
                ..AdamWConfig::default()
            },
            &store,
        );
        Self {
            model,
            store,
            optimizer,
            targets_only: ModelInput::for_model(b, Decode::Targets, config),
            all: ModelInput::for_model(b, Decode::All, config),
            shards: Vec::new(),
            shard_costs: Vec::new(),
            pools: ShardPools::default(),
        }
    }

    /// As [`TrainBencher::new`], with [`TrainBencher::sharded_step`] stepping on `shards`
    /// (the same windows as `b`, [`bench_shards`]).
    pub fn with_shards(config: &ModelConfig, b: &Batch, shards: &[Batch]) -> Self {
        let mut bencher = Self::new(config, b);
        bencher.shards = shards
            .iter()
            .map(|s| {
                (
                    ModelInput::for_model(s, Decode::Targets, config),
                    ModelInput::for_model(s, Decode::All, config),
                )
            })
            .collect();
        bencher.shard_costs = shards
            .iter()
            .map(|s| (s.scenes * s.agents + s.target.iter().filter(|&&t| t).count()) as u64)
            .collect();
        bencher
    }

    /// One training step on one tape over the whole batch (training with `shards = 1`),
    /// with the default `[train]` settings (ε at its start, `α`, the distance, clipping, the
    /// peak learning rate): forward, loss, backward ([`crate::train::pass`]), clipping,
    /// AdamW. Returns the loss.
    pub fn train_step(&mut self, decode: Decode) -> f32 {
        let (loss, grads) = self.one_tape_gradients(decode);
        self.update(grads);
        loss
    }

    /// One training step as training takes it on sharded batches: each shard's forward,
    /// loss and backward on its own tape, side by side ([`ShardPools`]), the gradients
    /// weighted by each shard's share of the targets and added in shard order, then
    /// clipping and AdamW. Without shards, [`TrainBencher::train_step`]. Returns the loss.
    pub fn sharded_step(&mut self, decode: Decode) -> f32 {
        let (loss, grads) = self.sharded_gradients(decode);
        self.update(grads);
        loss
    }

    /// The loss and its gradient on one tape over the whole batch.
    fn one_tape_gradients(&self, decode: Decode) -> (f32, Vec<autograd::Tensor<f32>>) {
        let x = input_for(&self.targets_only, &self.all, decode);
        let pass = forward_backward(&self.model, &self.store, x, 0, step_loss());
        (pass.total, pass.grads)
    }

    /// The loss and its gradient as the sum of the shards' (one tape without shards).
    fn sharded_gradients(&mut self, decode: Decode) -> (f32, Vec<autograd::Tensor<f32>>) {
        if self.shards.len() < 2 {
            return self.one_tape_gradients(decode);
        }
        let spec = step_loss();
        let targets = |x: &ModelInput<f32>| x.target.iter().filter(|&&v| v).count();
        let total: usize = self.shards.iter().map(|(x, _)| targets(x)).sum();
        let (model, store) = (&self.model, &self.store);
        let results = self
            .pools
            .map(&self.shards, &self.shard_costs, |s, (x_targets, x_all)| {
                let x = input_for(x_targets, x_all, decode);
                let w = targets(x_targets) as f64 / total.max(1) as f64;
                ShardResult::weighted(forward_backward(model, store, x, s as u64, spec), w)
            });
        let sum = ShardResult::sum(results);
        (sum.parts[0] as f32, sum.grads)
    }

    /// Clipping and AdamW at the default settings.
    fn update(&mut self, mut grads: Vec<autograd::Tensor<f32>>) {
        let t = TrainConfig::default();
        clip_grad_norm(&mut grads, t.clip_norm);
        self.optimizer.update(&mut self.store, &grads, t.lr);
    }

    /// One inference forward without a tape. Returns the first log-probability.
    pub fn inference(&self, decode: Decode) -> f32 {
        let tape = Tape::no_grad();
        let p = self.store.bind(&tape, Mode::Eval);
        self.model
            .forward(&p, input_for(&self.targets_only, &self.all, decode))
            .log_probs
            .value()
            .data()[0]
    }

    /// One inference forward per shard, side by side ([`ShardPools`]), without a tape;
    /// without shards, [`TrainBencher::inference`]. Returns the first log-probability.
    pub fn sharded_inference(&mut self, decode: Decode) -> f32 {
        if self.shards.len() < 2 {
            return self.inference(decode);
        }
        let (model, store) = (&self.model, &self.store);
        let first = self
            .pools
            .map(&self.shards, &self.shard_costs, |_, (x_targets, x_all)| {
                let tape = Tape::no_grad();
                let p = store.bind(&tape, Mode::Eval);
                model
                    .forward(&p, input_for(x_targets, x_all, decode))
                    .log_probs
                    .value()
                    .data()[0]
            });
        first[0]
    }
}

/// The loss of a benchmark step: the default `[train]` settings, ε at its start.
fn step_loss() -> LossSpec {
    let t = TrainConfig::default();
    LossSpec::of(&t, t.eps_start, Descend::Total)
}

/// The prepared input for `decode` (a free function so a step can borrow it beside the
/// mutable store and optimiser).
fn input_for<'a>(
    targets_only: &'a ModelInput<f32>,
    all: &'a ModelInput<f32>,
    decode: Decode,
) -> &'a ModelInput<f32> {
    match decode {
        Decode::Targets => targets_only,
        Decode::All => all,
    }
}

/// Times training steps and inference of `config` on `b` (the step on `shards`, the same
/// windows cut as training cuts them, [`bench_shards`]), `reps` repetitions each after
/// warm-up.
pub fn bench_train(config: &ModelConfig, b: &Batch, shards: &[Batch], reps: usize) -> TrainBench {
    let mut bencher = TrainBencher::with_shards(config, b, shards);
    let warm = reps.clamp(1, 5);
    // Each phase's peak resident memory is reset before it: what the step as training runs
    // it needs, not the one-tape step's larger tapes. (Memory a phase frees stays with the
    // allocator, so a phase's peak includes what the phases before it held at most.)
    let (train_step_ms, train_step_peak_mib) = peak_of(|| {
        time_ms(reps, warm, || {
            std::hint::black_box(bencher.sharded_step(Decode::Targets));
        })
    });
    let (train_step_all_agents_ms, train_step_all_agents_peak_mib) = peak_of(|| {
        time_ms(reps, warm, || {
            std::hint::black_box(bencher.sharded_step(Decode::All));
        })
    });
    let (inference_ms, inference_peak_mib) = peak_of(|| {
        time_ms(reps, warm, || {
            std::hint::black_box(bencher.inference(Decode::All));
        })
    });
    let inference_targets_ms = time_ms(reps, warm, || {
        std::hint::black_box(bencher.inference(Decode::Targets));
    });
    let inference_sharded_ms = time_ms(reps, warm, || {
        std::hint::black_box(bencher.sharded_inference(Decode::All));
    });
    // Last: its one tape over the whole batch is the largest, and the allocator keeps what a
    // phase freed, so a later phase's peak would start from it.
    let (train_step_one_tape_ms, train_step_one_tape_peak_mib) = peak_of(|| {
        time_ms(reps, warm, || {
            std::hint::black_box(bencher.train_step(Decode::Targets));
        })
    });
    TrainBench {
        r#impl: "rankformer-rs".into(),
        threads: rayon::current_num_threads(),
        kernels: nn::attention::kernel_description(),
        scenes: b.scenes,
        agents: b.agent_mask.iter().filter(|&&m| m).count(),
        targets: b.target.iter().filter(|&&t| t).count(),
        padded_slots: b.scenes * b.agents,
        shards: shards.len().max(1),
        train_step_ms,
        train_step_one_tape_ms,
        train_step_all_agents_ms,
        inference_ms,
        inference_targets_ms,
        inference_sharded_ms,
        train_step_peak_mib,
        train_step_one_tape_peak_mib,
        train_step_all_agents_peak_mib,
        inference_peak_mib,
        reps,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The simulator's windows and the paper's model, shrunk (a test-sized forward).
    fn setup() -> (Vec<Window>, ModelConfig, SceneConfig) {
        let (w, config, scene) = simulator_windows();
        let config = ModelConfig {
            d_model: 16,
            ffn: 32,
            ..config
        };
        (w, config, scene)
    }

    /// The sharded step descends the whole batch's mean loss: the same loss and gradient as
    /// one tape over the batch, up to f32 rounding; the shards hold every window once; the
    /// sharded inference runs each shard's own forward.
    #[test]
    fn the_sharded_step_is_the_one_tape_step() {
        let (w, config, scene) = setup();
        let whole = bench_batch(&w, 6, &scene);
        let shards = bench_shards(&w, 6, &scene, &config, 2);
        assert_eq!(shards.len(), 2);
        assert_eq!(shards.iter().map(|s| s.scenes).sum::<usize>(), whole.scenes);
        let count = |b: &Batch| b.target.iter().filter(|&&t| t).count();
        assert_eq!(shards.iter().map(count).sum::<usize>(), count(&whole));
        assert!(
            shards.iter().all(|s| count(s) > 0),
            "a shard without targets"
        );
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("a pool");
        let ((l1, g1), (l2, g2), (inferred, want)) = pool.install(|| {
            let mut sharded = TrainBencher::with_shards(&config, &whole, &shards);
            // The sharded inference's figure is shard 0's own forward.
            let alone = TrainBencher::new(&config, &shards[0]).inference(Decode::All);
            (
                sharded.one_tape_gradients(Decode::Targets),
                sharded.sharded_gradients(Decode::Targets),
                (sharded.sharded_inference(Decode::All), alone),
            )
        });
        assert_eq!(
            inferred.to_bits(),
            want.to_bits(),
            "{inferred} against {want}"
        );
        assert!(
            (l1 - l2).abs() <= 1e-5 * l1.abs(),
            "loss {l1} on one tape, {l2} sharded"
        );
        let largest = g1
            .iter()
            .flat_map(|g| g.data().iter())
            .fold(0f32, |m, v| m.max(v.abs()));
        assert!(largest > 0.0, "a zero gradient");
        for (a, b) in g1.iter().zip(&g2) {
            for (x, y) in a.data().iter().zip(b.data()) {
                assert!(
                    (x - y).abs() <= 1e-4 * largest,
                    "gradient {x} on one tape, {y} sharded (largest {largest})"
                );
            }
        }
    }
}
