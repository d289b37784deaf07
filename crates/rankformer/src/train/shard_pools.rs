//! Where a step's shards run: each on a rayon pool of one thread of its own, so that a
//! shard's kernels run sequentially while the shards run side by side.
//!
//! Inside the global pool every kernel splits its work over all the pool's threads (faer's
//! parallel GEMM waits for its parts at a barrier). With two shards on two threads, each
//! shard's kernels would then wait for the thread busy with the other shard (the waiting
//! itself — `sched_yield`, futex waits and faer's barrier — was ≈ 7% of the samples of the
//! one-tape step on a 2-vCPU AMD EPYC, Zen 4; docs/benchmarks.md, item 25). On a pool of one
//! thread, `rayon::current_num_threads()` is 1, so every kernel takes its sequential path,
//! which gives the same bits as its parallel one (blocks are fixed by the shapes, not the
//! thread count): the numbers of a run do not change.

use autograd::Tensor;
use rayon::prelude::*;

use super::pass::PassResult;

/// One shard's gradient of its mean loss and its loss parts `[total, traj, prob]`.
pub(crate) struct ShardResult {
    /// One gradient per parameter.
    pub grads: Vec<Tensor<f32>>,
    /// `[L, L_traj, L_prob]` of the shard.
    pub parts: [f64; 3],
}

impl ShardResult {
    /// A pass's gradients and parts, scaled by `w` (the shard's share of the targets).
    pub fn weighted(pass: PassResult, w: f64) -> Self {
        let mut r = Self {
            grads: pass.grads,
            parts: [pass.total as f64, pass.traj as f64, pass.prob as f64],
        };
        if w != 1.0 {
            let wf = w as f32;
            for g in &mut r.grads {
                g.data_mut().iter_mut().for_each(|x| *x *= wf);
            }
            r.parts = r.parts.map(|v| v * w);
        }
        r
    }

    /// The shards' weighted gradients and parts added in shard order (a fixed order: the
    /// same bits whatever ran them).
    ///
    /// # Panics
    /// If there is no shard.
    pub fn sum(results: Vec<ShardResult>) -> ShardResult {
        let mut results = results.into_iter();
        let mut acc = results
            .next()
            .expect("ShardResult::sum: at least one shard");
        for r in results {
            for (g, h) in acc.grads.iter_mut().zip(&r.grads) {
                g.data_mut()
                    .iter_mut()
                    .zip(h.data())
                    .for_each(|(a, b)| *a += b);
            }
            for (a, b) in acc.parts.iter_mut().zip(r.parts) {
                *a += b;
            }
        }
        acc
    }
}

/// One single-thread pool per shard index, made when first needed and kept for the run.
#[derive(Default)]
pub struct ShardPools {
    pools: Vec<rayon::ThreadPool>,
}

impl ShardPools {
    /// `f(s, &items[s])` for every shard `s`, results in shard order. With one shard, or on a
    /// pool of one thread, on the rayon workers as they are (a single shard keeps the
    /// kernels' own parallelism); else side by side on the rayon workers, each shard on its
    /// own pool.
    ///
    /// # Panics
    /// If a pool's thread cannot be started (the operating system refused a thread).
    pub fn map<T: Sync, R: Send>(
        &mut self,
        items: &[T],
        f: impl Fn(usize, &T) -> R + Sync,
    ) -> Vec<R> {
        if items.len() <= 1 || rayon::current_num_threads() <= 1 {
            // Still on a worker of the caller's pool: kernels called from outside a pool
            // would hand every parallel loop to the pool and wait for it.
            return items
                .par_iter()
                .enumerate()
                .map(|(s, it)| f(s, it))
                .collect();
        }
        while self.pools.len() < items.len() {
            let index = self.pools.len();
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .thread_name(move |_| format!("rankformer-shard-{index}"))
                .build()
                .unwrap_or_else(|e| panic!("ShardPools: cannot start shard {index}'s thread: {e}"));
            self.pools.push(pool);
        }
        let pools = &self.pools;
        items
            .par_iter()
            .enumerate()
            .map(|(s, it)| pools[s].install(|| f(s, it)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::ShardPools;

    fn two_threads() -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("a pool")
    }

    #[test]
    fn shards_run_on_one_thread_each_and_keep_their_order() {
        let global = two_threads();
        let mut pools = ShardPools::default();
        let out = global.install(|| {
            pools.map(&[10, 20, 30], |s, &v| {
                (
                    s,
                    v,
                    rayon::current_num_threads(),
                    std::thread::current().name().map(String::from),
                )
            })
        });
        let got: Vec<(usize, i32, usize)> = out.iter().map(|&(s, v, n, _)| (s, v, n)).collect();
        assert_eq!(got, vec![(0, 10, 1), (1, 20, 1), (2, 30, 1)]);
        for (s, (.., name)) in out.iter().enumerate() {
            assert_eq!(
                name.as_deref(),
                Some(format!("rankformer-shard-{s}").as_str())
            );
        }
    }

    #[test]
    fn one_shard_keeps_the_callers_pool() {
        let global = two_threads();
        let mut pools = ShardPools::default();
        let out = global.install(|| pools.map(&[7], |_, &v| (v, rayon::current_num_threads())));
        assert_eq!(out, vec![(7, 2)]);
        assert!(pools.pools.is_empty(), "no pool made for a single shard");
    }
}
