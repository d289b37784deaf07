//! `rankformer demo`: an end-to-end use of the engine on synthetic trajectories.
//!
//! Tracks are arcs with a random speed, heading and turn rate, observed for 8 steps and
//! predicted for 12 (the ETH/UCY horizon). An MLP with layer norm maps the observed
//! displacements to the future ones and is trained with plain SGD with momentum; its ADE is
//! compared with constant velocity on held-out tracks.

use autograd::{Tape, Tensor, Var};
use clap::Args;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const OBS: usize = 8;
const PRED: usize = 12;

/// Options of `rankformer demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// Random seed (tracks, initial weights, batch order).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Training epochs.
    #[arg(long, default_value_t = 30)]
    epochs: usize,
    /// Hidden width of the MLP.
    #[arg(long, default_value_t = 64)]
    hidden: usize,
}

/// Observed and future displacements of `n` arcs, `[n, 2·OBS]` and `[n, 2·PRED]`.
fn arcs(n: usize, rng: &mut ChaCha8Rng) -> (Tensor<f32>, Tensor<f32>) {
    let mut obs = Vec::with_capacity(n * 2 * OBS);
    let mut fut = Vec::with_capacity(n * 2 * PRED);
    for _ in 0..n {
        let speed: f32 = rng.random_range(0.2..0.6);
        let mut heading: f32 = rng.random_range(0.0..std::f32::consts::TAU);
        let turn: f32 = rng.random_range(-0.12..0.12);
        for t in 0..OBS + PRED {
            heading += turn;
            let step = [speed * heading.cos(), speed * heading.sin()];
            if t < OBS {
                obs.extend(step)
            } else {
                fut.extend(step)
            }
        }
    }
    (
        Tensor::from_vec(obs, &[n, 2 * OBS]),
        Tensor::from_vec(fut, &[n, 2 * PRED]),
    )
}

/// Average displacement error of predicted vs true future displacements (`[n, 2·PRED]`).
fn ade(pred: &Tensor<f32>, truth: &Tensor<f32>) -> f32 {
    let n = pred.shape()[0];
    let mut total = 0.0;
    for i in 0..n {
        let (mut px, mut py, mut tx, mut ty) = (0.0, 0.0, 0.0, 0.0);
        for t in 0..PRED {
            let k = i * 2 * PRED + 2 * t;
            px += pred.data()[k];
            py += pred.data()[k + 1];
            tx += truth.data()[k];
            ty += truth.data()[k + 1];
            total += ((px - tx).powi(2) + (py - ty).powi(2)).sqrt();
        }
    }
    total / (n * PRED) as f32
}

struct Mlp {
    params: Vec<Tensor<f32>>,
}

impl Mlp {
    fn new(hidden: usize, rng: &mut ChaCha8Rng) -> Self {
        let (i, o) = (2 * OBS, 2 * PRED);
        let glorot = |a: usize, b: usize| (2.0 / (a + b) as f64).sqrt();
        Self {
            params: vec![
                Tensor::randn(&[i, hidden], glorot(i, hidden), rng),
                Tensor::zeros(&[hidden]),
                Tensor::ones(&[hidden]),
                Tensor::zeros(&[hidden]),
                Tensor::randn(&[hidden, o], glorot(hidden, o), rng),
                Tensor::zeros(&[o]),
            ],
        }
    }

    fn forward(p: &[Var<f32>], x: &Var<f32>) -> Var<f32> {
        let h = x
            .matmul(&p[0])
            .add(&p[1])
            .layer_norm(&p[2], &p[3], 1e-5)
            .gelu();
        h.matmul(&p[4]).add(&p[5])
    }
}

/// Runs the demo and prints per-epoch loss and the final comparison.
pub fn run(args: &DemoArgs) -> Result<(), String> {
    if args.epochs == 0 || args.hidden == 0 {
        return Err("--epochs and --hidden must be positive".into());
    }
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let (train_x, train_y) = arcs(4096, &mut rng);
    let (test_x, test_y) = arcs(1024, &mut rng);
    let mut model = Mlp::new(args.hidden, &mut rng);
    let mut velocity: Vec<Tensor<f32>> = model
        .params
        .iter()
        .map(|p| Tensor::zeros(p.shape()))
        .collect();
    let (batch, lr, momentum) = (128, 0.05f32, 0.9f32);
    let n = train_x.shape()[0];
    for epoch in 1..=args.epochs {
        let mut order: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            order.swap(i, rng.random_range(0..=i));
        }
        let mut epoch_loss = 0.0;
        for chunk in order.chunks(batch) {
            let tape = Tape::new();
            let x = tape.constant(train_x.clone()).index_select(0, chunk);
            let y = tape.constant(train_y.clone()).index_select(0, chunk);
            let p: Vec<Var<f32>> = model.params.iter().map(|t| tape.leaf(t.clone())).collect();
            let loss = Mlp::forward(&p, &x).mse(&y);
            epoch_loss += loss.value().item() * chunk.len() as f32;
            let grads = tape.backward(&loss);
            for ((param, vel), leaf) in model.params.iter_mut().zip(&mut velocity).zip(&p) {
                let g = grads.get_or_zeros(leaf);
                for ((w, v), &g) in param
                    .data_mut()
                    .iter_mut()
                    .zip(vel.data_mut())
                    .zip(g.data())
                {
                    *v = momentum * *v + g;
                    *w -= lr * *v;
                }
            }
        }
        if epoch == 1 || epoch % 5 == 0 || epoch == args.epochs {
            say!("epoch {epoch:>3}  train mse {:.5}", epoch_loss / n as f32);
        }
    }
    let tape = Tape::no_grad();
    let p: Vec<Var<f32>> = model
        .params
        .iter()
        .map(|t| tape.constant(t.clone()))
        .collect();
    let pred = Mlp::forward(&p, &tape.constant(test_x.clone()));
    let last = test_x.data();
    let cv = Tensor::from_fn(test_y.shape(), |k| {
        let (i, c) = (k / (2 * PRED), k % 2);
        last[i * 2 * OBS + 2 * (OBS - 1) + c]
    });
    say!(
        "held-out ADE over {PRED} steps: MLP {:.4}  constant velocity {:.4}",
        ade(pred.value(), &test_y),
        ade(&cv, &test_y)
    );
    Ok(())
}
