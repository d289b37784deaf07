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
use crate::train::TrainConfig;
use crate::train::pass::{Descend, LossSpec, forward_backward};

/// The benchmark batch: `n` windows evenly spaced (indices `j·⌊len/n⌋`) in the file-sorted
/// list of windows with at least one fully observed agent, unrotated, uncapped — the batch
/// `../shared/bench/torch_ref/train.py --bench-steps` builds.
pub fn bench_batch(windows: &[Window], n: usize, scene_config: &SceneConfig) -> Batch {
    let eligible: Vec<&Window> = windows
        .iter()
        .filter(|w| w.targets().next().is_some())
        .collect();
    let step = (eligible.len() / n).max(1);
    let scenes: Vec<_> = (0..n.min(eligible.len()))
        .map(|j| scene(eligible[j * step], scene_config, 0.0))
        .collect();
    let refs: Vec<_> = scenes.iter().collect();
    batch(&refs, None)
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
    /// Forward, backward, clipping and AdamW, decoding the targets only (what training
    /// does), ms.
    pub train_step_ms: f64,
    /// The same decoding every real agent (the PyTorch reference's work), ms.
    pub train_step_all_agents_ms: f64,
    /// Inference forward decoding every real agent (the reference's work), ms.
    pub inference_ms: f64,
    /// Inference forward decoding the targets only (what evaluation does), ms.
    pub inference_targets_ms: f64,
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
            targets_only: ModelInput::from_batch_decoding(b, Decode::Targets, config.agent_frame),
            all: ModelInput::from_batch_decoding(b, Decode::All, config.agent_frame),
        }
    }

    /// One training step as training takes it with the default `[train]` settings (ε at
    /// its start, `α`, the distance, clipping, the peak learning rate): forward, loss,
    /// backward ([`crate::train::pass`]), clipping, AdamW. Returns the loss.
    pub fn train_step(&mut self, decode: Decode) -> f32 {
        let t = TrainConfig::default();
        let x = input_for(&self.targets_only, &self.all, decode);
        let spec = LossSpec::of(&t, t.eps_start, Descend::Total);
        let mut pass = forward_backward(&self.model, &self.store, x, 0, spec);
        clip_grad_norm(&mut pass.grads, t.clip_norm);
        self.optimizer.update(&mut self.store, &pass.grads, t.lr);
        pass.total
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

/// Times training steps and inference of `config` on `b`, `reps` repetitions each after
/// warm-up.
pub fn bench_train(config: &ModelConfig, b: &Batch, reps: usize) -> TrainBench {
    let mut bencher = TrainBencher::new(config, b);
    let warm = reps.clamp(1, 5);
    let train_step_ms = time_ms(reps, warm, || {
        std::hint::black_box(bencher.train_step(Decode::Targets));
    });
    let train_step_all_agents_ms = time_ms(reps, warm, || {
        std::hint::black_box(bencher.train_step(Decode::All));
    });
    let inference_ms = time_ms(reps, warm, || {
        std::hint::black_box(bencher.inference(Decode::All));
    });
    let inference_targets_ms = time_ms(reps, warm, || {
        std::hint::black_box(bencher.inference(Decode::Targets));
    });
    TrainBench {
        r#impl: "rankformer-rs".into(),
        threads: rayon::current_num_threads(),
        kernels: nn::attention::kernel_description(),
        scenes: b.scenes,
        agents: b.agent_mask.iter().filter(|&&m| m).count(),
        targets: b.target.iter().filter(|&&t| t).count(),
        padded_slots: b.scenes * b.agents,
        train_step_ms,
        train_step_all_agents_ms,
        inference_ms,
        inference_targets_ms,
        reps,
    }
}
