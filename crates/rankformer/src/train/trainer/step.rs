//! One optimiser step: this rank's share of the batch, forward, loss, backward, the
//! all-reduce of a data-parallel group, clipping and AdamW.

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use trajdata::batch::{augmentation, pace_level, reversal, shuffled};
use trajdata::jitter::jittered;
use trajdata::scene::Transform;
use trajdata::window::Window;

use super::Trainer;
use crate::loss::window_mass;
use crate::train::balance::{WindowSize, balance, padded_shards, shard_cost, window_cost};
use crate::train::error::{TrainError, check_blow_up, clip_checked};
use crate::train::pass::{Descend, LossSpec, forward_backward, training_input};
use crate::train::shard_pools::ShardResult;

/// A per-step seed from the run seed (SplitMix64 finaliser).
fn mix(seed: u64, step: u64) -> u64 {
    let mut z = seed ^ step.wrapping_add(1).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Salt of the per-window streams of observation noise (apart from the step's own stream).
const NOISE_STREAM: u64 = 0x6a09_e667_f3bc_c908;

/// What a shard's forward and backward read (shared, read-only, by the rayon workers).
struct ShardContext<'a> {
    config: &'a crate::train::RunConfig,
    data: &'a crate::train::TrainData,
    model: &'a crate::model::RankFormer,
    store: &'a nn::ParamStore<f32>,
}

impl ShardContext<'_> {
    /// Forward and backward of the windows `at` (positions in the step's batch, whose drawn
    /// windows and transforms are `drawn`) on a tape of their own, the result scaled by
    /// `weight` (the shard's share of the targets).
    fn gradients(
        &self,
        at: &[usize],
        drawn: &[(&Window, Transform)],
        eps: f64,
        seed: u64,
        weight: f64,
    ) -> ShardResult {
        let t = &self.config.train;
        let x = training_input(
            at.iter().map(|&i| drawn[i]),
            &self.data.scene,
            t,
            &self.config.model,
        );
        let pass = forward_backward(
            self.model,
            self.store,
            &x,
            seed,
            LossSpec::of(t, eps, Descend::Total),
        );
        ShardResult::weighted(pass, weight)
    }
}

impl Trainer<'_> {
    /// One optimiser step on the next batch; returns the windows it used (the whole
    /// batch's, over every rank).
    pub(super) fn step(&mut self) -> Result<usize, TrainError> {
        let started = Instant::now();
        let t = &self.config.train;
        let order = shuffled(self.data.train.len(), t.seed, self.state.epoch);
        let start = self.state.batch_in_epoch * t.batch_scenes;
        let indices = &order[start..(start + t.batch_scenes).min(order.len())];
        let step_seed = mix(t.seed, self.state.step);
        let mut rng = ChaCha8Rng::seed_from_u64(step_seed);
        // Transforms are drawn for the whole batch, in order, so a rank's share sees the
        // transforms one process would give it. A window other than the forward one (played
        // backwards, or paced) is measured itself: its targets can differ (partial targets
        // are promoted in each variant on its own frames).
        let mut costs: Vec<u64> = Vec::with_capacity(indices.len());
        let mut counts: Vec<usize> = Vec::with_capacity(indices.len());
        let mut sizes: Vec<WindowSize> = Vec::with_capacity(indices.len());
        let drawn: Vec<(&Window, Transform)> = indices
            .iter()
            .map(|&i| {
                let transform = augmentation(&mut rng, t.rotate, t.mirror, t.scale_augment);
                let reversed = reversal(&mut rng, t.reverse_augment);
                let pace = pace_level(&mut rng, t.pace_augment);
                let paced = pace.and_then(|q| self.data.train_paced[q][i].as_ref());
                let window = match (reversed, paced) {
                    (true, _) => &self.data.train_reversed[i],
                    (false, Some(w)) => w,
                    (false, None) => &self.data.train[i],
                };
                if !std::ptr::eq(window, &self.data.train[i]) {
                    let model = &self.config.model;
                    costs.push(window_cost(window, model, t.max_agents));
                    counts.push(window.targets().count());
                    sizes.push(WindowSize::of(window, t.max_agents));
                } else {
                    costs.push(self.train_costs[i]);
                    counts.push(self.target_counts[i]);
                    sizes.push(self.train_sizes[i]);
                }
                (window, transform)
            })
            .collect();
        // Observation noise: each window of the batch jittered from a stream of its own (its
        // position in the batch), so a rank's share is what one process would give it; the
        // presence of every agent is unchanged, so are the costs and sizes above. Drawn only
        // when on (a run without it draws what it drew before the option existed).
        let noisy: Vec<Window> = if t.obs_noise > 0.0 {
            drawn
                .iter()
                .enumerate()
                .map(|(at, (w, _))| {
                    let mut stream =
                        ChaCha8Rng::seed_from_u64(mix(step_seed ^ NOISE_STREAM, at as u64));
                    jittered(
                        w,
                        self.data.scene.obs,
                        t.obs_noise,
                        t.obs_noise_exact,
                        &mut stream,
                    )
                })
                .collect()
        } else {
            Vec::new()
        };
        let drawn: Vec<(&Window, Transform)> = if t.obs_noise > 0.0 {
            noisy
                .iter()
                .zip(&drawn)
                .map(|(w, &(_, tr))| (w, tr))
                .collect()
        } else {
            drawn
        };
        // This rank's windows of the batch (in batch order), balanced by estimated cost.
        let mine: Vec<usize> = balance(&costs, self.group.size())
            .into_iter()
            .enumerate()
            .filter(|&(_, r)| r == self.group.rank())
            .map(|(at, _)| at)
            .collect();
        // What each window weighs in the batch's loss: its targets (exactly, at the default
        // `train.window_balance = 0`), or its `window_mass`.
        let mass = |at: usize| window_mass(counts[at], t.window_balance);
        let batch_mass: f64 = (0..counts.len()).map(mass).sum();
        let local_mass: f64 = mine.iter().map(|&at| mass(at)).sum();
        let eps = self.eps();
        let lr = self.schedule().at(self.state.step + 1);
        // This rank's gradient of its share's mean loss, weighted by its share of the batch's
        // targets: the sum over ranks is the gradient of the whole batch's mean loss.
        let weight = local_mass / batch_mass.max(1.0);
        let (mut grads, parts) = if mine.is_empty() {
            let zeros = self
                .store
                .iter()
                .map(|p| autograd::Tensor::zeros(p.value.shape()))
                .collect();
            (zeros, [0.0f64; 3])
        } else {
            // This rank's windows split again into `train.shards` fixed shards of even
            // estimated time, padding counted (independent of the thread count), each with
            // its own forward and backward on its own tape, in parallel on the rayon
            // workers; the shards' gradients, each weighted by its share of the targets, are
            // added in shard order. So the same seed gives the same numbers on 1 or 2
            // threads.
            let count = t.shards.clamp(1, mine.len());
            let mine_sizes: Vec<WindowSize> = mine.iter().map(|&at| sizes[at]).collect();
            let shard_of = padded_shards(&mine_sizes, count, &self.config.model);
            let shards: Vec<Vec<usize>> = (0..count)
                .map(|s| {
                    mine.iter()
                        .zip(&shard_of)
                        .filter(|&(_, &r)| r == s)
                        .map(|(&at, _)| at)
                        .collect()
                })
                .filter(|v: &Vec<usize>| !v.is_empty())
                .collect();
            let shard_costs: Vec<u64> = shards
                .iter()
                .map(|shard| {
                    let sizes: Vec<WindowSize> = shard.iter().map(|&at| sizes[at]).collect();
                    shard_cost(&sizes, &self.config.model)
                })
                .collect();
            let single = shards.len() == 1;
            let ctx = ShardContext {
                config: &self.config,
                data: self.data,
                model: &self.model,
                store: &self.store,
            };
            let drawn = &drawn;
            // One worker per thread, each on a pool of one thread of its own (`ShardPools`),
            // takes the next shard, costliest first: a shard's kernels run sequentially
            // instead of waiting for the thread busy with another shard.
            let results: Vec<ShardResult> =
                self.shard_pools.map(&shards, &shard_costs, |s, windows| {
                    let shard_mass: f64 = windows.iter().map(|&at| mass(at)).sum();
                    // One shard keeps the step's own seed (the numbers of earlier versions).
                    let seed = if single {
                        step_seed
                    } else {
                        mix(step_seed, s as u64)
                    };
                    let weight = shard_mass / local_mass.max(1.0);
                    ctx.gradients(windows, drawn, eps, seed, weight)
                });
            let ShardResult { mut grads, parts } = ShardResult::sum(results);
            if self.group.size() > 1 {
                let w = weight as f32;
                for g in &mut grads {
                    g.data_mut().iter_mut().for_each(|x| *x *= w);
                }
            }
            (grads, parts.map(|v| v * weight))
        };
        let [mut total, mut traj, mut prob] = parts;
        if self.group.size() > 1 {
            let reduce_start = Instant::now();
            // One flat buffer: every gradient, then the loss parts.
            let mut flat: Vec<f32> = Vec::with_capacity(self.store.num_elements() + 3);
            for g in &grads {
                flat.extend_from_slice(g.data());
            }
            flat.extend(parts.iter().map(|&v| v as f32));
            // Rank 0's clock rides along, so budget decisions agree on every rank.
            flat.push(if self.group.is_root() {
                self.seconds() as f32
            } else {
                0.0
            });
            self.group.sum_f32(&mut flat);
            let mut at = 0;
            for g in &mut grads {
                let n = g.numel();
                g.data_mut().copy_from_slice(&flat[at..at + n]);
                at += n;
            }
            [total, traj, prob] = [flat[at] as f64, flat[at + 1] as f64, flat[at + 2] as f64];
            self.root_clock = flat[at + 3] as f64;
            self.reduce_seconds += reduce_start.elapsed().as_secs_f64();
        }
        if total.is_finite() {
            let first = *self.state.first_loss.get_or_insert(total);
            check_blow_up(total, first, self.state.step + 1, self.state.epoch)?;
        }
        // Frozen parameters (the anchors) neither move nor count toward the clipped norm.
        for (g, _) in grads.iter_mut().zip(&self.trainable).filter(|(_, t)| !**t) {
            g.data_mut().fill(0.0);
        }
        clip_checked(
            &mut grads,
            t.clip_norm,
            ("loss", total),
            self.state.step + 1,
            self.state.epoch,
        )?;
        self.optimizer
            .update_masked(&mut self.store, &grads, lr, &self.trainable);
        if let Some(average) = &mut self.average {
            average.update(&self.store);
        }
        self.state.step += 1;
        self.state.batch_in_epoch += 1;
        let sums = &mut self.state.epoch_sums;
        sums[0] += total;
        sums[1] += traj;
        sums[2] += prob;
        sums[3] += 1.0;
        self.step_seconds += started.elapsed().as_secs_f64();
        self.session_steps += 1;
        Ok(indices.len())
    }
}
