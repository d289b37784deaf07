//! One optimiser step: this rank's share of the batch, forward, loss, backward, the
//! all-reduce of a data-parallel group, clipping and AdamW.

use std::time::Instant;

use autograd::Tape;
use nn::Mode;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use trajdata::batch::{augmentation, batch, shuffled};
use trajdata::scene::scene_transformed;

use super::Trainer;
use crate::input::{Decode, ModelInput};
use crate::loss::rankformer_loss;
use crate::train::balance::balance;
use crate::train::error::{TrainError, clip_checked};

/// A per-step seed from the run seed (SplitMix64 finaliser).
fn mix(seed: u64, step: u64) -> u64 {
    let mut z = seed ^ step.wrapping_add(1).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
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
        // Angles are drawn for the whole batch, in order, so a rank's share sees the angles
        // one process would give it.
        let augment: Vec<(f64, bool)> = indices
            .iter()
            .map(|_| augmentation(&mut rng, t.rotate, t.mirror))
            .collect();
        // This rank's windows of the batch (in batch order), balanced by estimated cost.
        let costs: Vec<u64> = indices.iter().map(|&i| self.train_costs[i]).collect();
        let mine: Vec<usize> = balance(&costs, self.group.size())
            .into_iter()
            .enumerate()
            .filter(|&(_, r)| r == self.group.rank())
            .map(|(at, _)| at)
            .collect();
        let batch_targets: usize = indices.iter().map(|&i| self.target_counts[i]).sum();
        let local_targets: usize = mine.iter().map(|&at| self.target_counts[indices[at]]).sum();
        let eps = self.eps();
        let lr = self.schedule().at(self.state.step + 1);
        // This rank's gradient of its share's mean loss, weighted by its share of the batch's
        // targets: the sum over ranks is the gradient of the whole batch's mean loss.
        let weight = local_targets as f64 / batch_targets.max(1) as f64;
        let (mut grads, parts) = if mine.is_empty() {
            let zeros = self
                .store
                .iter()
                .map(|p| autograd::Tensor::zeros(p.value.shape()))
                .collect();
            (zeros, [0.0f64; 3])
        } else {
            let scenes: Vec<_> = mine
                .iter()
                .map(|&at| {
                    let (angle, mirror) = augment[at];
                    scene_transformed(
                        &self.data.train[indices[at]],
                        &self.data.scene,
                        angle,
                        mirror,
                    )
                })
                .collect();
            let refs: Vec<_> = scenes.iter().collect();
            let x = ModelInput::<f32>::from_batch_decoding(
                &batch(&refs, t.max_agents),
                Decode::Targets,
                self.config.model.agent_frame,
            );
            let tape = Tape::new();
            let p = self.store.bind(&tape, Mode::Train { seed: step_seed });
            let loss = rankformer_loss(
                &self.model.forward(&p, &x),
                &x,
                eps,
                t.alpha,
                t.distance(),
                t.ranker_temperature,
            );
            let total = loss.total.value().item() as f64;
            let mut grads = p.gradients(&tape.backward(&loss.total));
            drop(p);
            if self.group.size() > 1 {
                let w = weight as f32;
                for g in &mut grads {
                    g.data_mut().iter_mut().for_each(|x| *x *= w);
                }
            }
            (
                grads,
                [
                    total * weight,
                    loss.traj as f64 * weight,
                    loss.prob as f64 * weight,
                ],
            )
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
        clip_checked(
            &mut grads,
            t.clip_norm,
            ("loss", total),
            self.state.step + 1,
            self.state.epoch,
        )?;
        self.optimizer.update(&mut self.store, &grads, lr);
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
