//! Where a step's shards run: one worker per thread, each on a rayon pool of one thread of
//! its own, so that a shard's kernels run sequentially while the workers run side by side,
//! each taking the next shard until none is left.
//!
//! Inside the global pool every kernel splits its work over all the pool's threads (faer's
//! parallel GEMM waits for its parts at a barrier). With two shards on two threads, each
//! shard's kernels would then wait for the thread busy with the other shard (the waiting
//! itself — `sched_yield`, futex waits and faer's barrier — was ≈ 7% of the samples of the
//! one-tape step on a 2-vCPU AMD EPYC, Zen 4; docs/benchmarks.md, item 25). On a pool of one
//! thread, `rayon::current_num_threads()` is 1, so every kernel takes its sequential path,
//! which gives the same bits as its parallel one (blocks are fixed by the shapes, not the
//! thread count): the numbers of a run do not change.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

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
        let rest: Vec<ShardResult> = results.collect();
        // Parameter by parameter in parallel; within one, the shards in shard order (the
        // same bits as one parameter after another).
        acc.grads.par_iter_mut().enumerate().for_each(|(i, g)| {
            for r in &rest {
                g.data_mut()
                    .iter_mut()
                    .zip(r.grads[i].data())
                    .for_each(|(a, b)| *a += b);
            }
        });
        for r in &rest {
            for (a, b) in acc.parts.iter_mut().zip(r.parts) {
                *a += b;
            }
        }
        acc
    }
}

/// The stack of a thread that only hands a pool its work and waits (the work runs on the
/// pool's own thread).
const WAITER_STACK_BYTES: usize = 64 << 10;

/// One single-thread pool per worker (as many as the caller's pool has threads), made when
/// first needed and kept for the run.
#[derive(Default)]
pub struct ShardPools {
    pools: Vec<rayon::ThreadPool>,
}

impl ShardPools {
    /// `f(s, &items[s])` for every shard `s`, results in shard order.
    ///
    /// With one shard, or on a pool of one thread, on the rayon workers as they are (a single
    /// shard keeps the kernels' own parallelism). Else one worker per thread of the caller's
    /// pool, each on a one-thread pool of its own, takes the next shard in order of `costs`
    /// (costliest first, ties in shard order) until none is left: more shards than threads
    /// even out unequal shards. Which worker ran a shard does not change its result.
    ///
    /// # Panics
    /// If `costs` and `items` differ in length, or a pool's thread or the thread that hands it
    /// its work cannot be started (the operating system refused a thread); a panic of `f` is
    /// passed on to the caller once every worker has stopped.
    pub fn map<T: Sync, R: Send>(
        &mut self,
        items: &[T],
        costs: &[u64],
        f: impl Fn(usize, &T) -> R + Sync,
    ) -> Vec<R> {
        assert_eq!(
            items.len(),
            costs.len(),
            "ShardPools::map: {} shards, {} costs",
            items.len(),
            costs.len()
        );
        let threads = rayon::current_num_threads();
        if items.len() <= 1 || threads <= 1 {
            // Still on a worker of the caller's pool: kernels called from outside a pool
            // would hand every parallel loop to the pool and wait for it.
            return items
                .par_iter()
                .enumerate()
                .map(|(s, it)| f(s, it))
                .collect();
        }
        let workers = threads.min(items.len());
        while self.pools.len() < workers {
            let index = self.pools.len();
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .thread_name(move |_| format!("rankformer-shard-{index}"))
                .build()
                .unwrap_or_else(|e| {
                    panic!("ShardPools: cannot start worker {index}'s thread: {e}")
                });
            self.pools.push(pool);
        }
        let mut order: Vec<usize> = (0..items.len()).collect();
        order.sort_by_key(|&s| (std::cmp::Reverse(costs[s]), s));
        let next = AtomicUsize::new(0);
        let slots: Vec<Mutex<Option<R>>> = items.iter().map(|_| Mutex::new(None)).collect();
        let work = || {
            while let Some(&s) = order.get(next.fetch_add(1, Ordering::Relaxed)) {
                let r = f(s, &items[s]);
                *slots[s].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
            }
        };
        // Each pool is handed its work by a plain thread of its own, which sleeps until the
        // pool is done. A rayon worker that called `install` would instead wait by stealing
        // and yielding: two such waiters beside the two busy shard threads kept four threads
        // runnable on two cores (about 87 involuntary context switches a step and up to 14%
        // more CPU time than one thread on an epoch; docs/benchmarks.md, session 39). Starting
        // and joining the two waiters costs about 0.1 ms a call on that machine, against a
        // step of 20–50 ms.
        std::thread::scope(|scope| {
            let waiters: Vec<_> = self.pools[..workers]
                .iter()
                .enumerate()
                .map(|(index, pool)| {
                    let work = &work;
                    std::thread::Builder::new()
                        .name(format!("rankformer-shard-waiter-{index}"))
                        .stack_size(WAITER_STACK_BYTES)
                        .spawn_scoped(scope, move || pool.install(work))
                        .unwrap_or_else(|e| {
                            panic!("ShardPools: cannot start worker {index}'s waiter: {e}")
                        })
                })
                .collect();
            for waiter in waiters {
                if let Err(panic) = waiter.join() {
                    std::panic::resume_unwind(panic);
                }
            }
        });
        slots
            .into_iter()
            .enumerate()
            .map(|(s, m)| {
                m.into_inner()
                    .unwrap_or_else(|e| e.into_inner())
                    .unwrap_or_else(|| panic!("ShardPools::map: shard {s} did not run"))
            })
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
        let items = [10, 20, 30, 40, 50];
        let out = global.install(|| {
            pools.map(&items, &[1, 5, 5, 2, 3], |s, &v| {
                (
                    s,
                    v * 2,
                    rayon::current_num_threads(),
                    std::thread::current().name().map(String::from),
                )
            })
        });
        let got: Vec<(usize, i32, usize)> = out.iter().map(|&(s, v, n, _)| (s, v, n)).collect();
        let want: Vec<(usize, i32, usize)> = (0..5).map(|s| (s, items[s] * 2, 1)).collect();
        assert_eq!(
            got, want,
            "every shard once, in shard order, on a one-thread pool"
        );
        let mut names: Vec<String> = out.iter().filter_map(|(.., n)| n.clone()).collect();
        names.sort();
        names.dedup();
        // Two workers for two threads, whatever the number of shards.
        assert!(pools.pools.len() == 2, "{} pools", pools.pools.len());
        for name in &names {
            assert!(
                name == "rankformer-shard-0" || name == "rankformer-shard-1",
                "{name}"
            );
        }
    }

    #[test]
    fn a_worker_takes_the_next_shard_when_it_is_free() {
        // One costly shard and four cheap ones on two workers: the costly shard starts
        // first and does not finish until the cheap ones have, so the other worker must run
        // all four meanwhile (a schedule fixed in advance would leave some behind it).
        use std::sync::atomic::{AtomicUsize, Ordering};
        let global = two_threads();
        let mut pools = ShardPools::default();
        let cheap_done = AtomicUsize::new(0);
        let out = global.install(|| {
            pools.map(&[0u64, 1, 2, 3, 4], &[1, 1, 100, 1, 1], |s, _| {
                if s == 2 {
                    let give_up = std::time::Instant::now() + std::time::Duration::from_secs(60);
                    while cheap_done.load(Ordering::SeqCst) < 4
                        && std::time::Instant::now() < give_up
                    {
                        std::thread::yield_now();
                    }
                    cheap_done.load(Ordering::SeqCst)
                } else {
                    cheap_done.fetch_add(1, Ordering::SeqCst);
                    0
                }
            })
        });
        assert_eq!(
            out[2], 4,
            "the cheap shards ran while the costly one was running"
        );
    }

    #[test]
    fn a_panicking_shard_reaches_the_caller_after_the_others_ran() {
        use std::sync::atomic::{AtomicUsize, Ordering};
        let global = two_threads();
        let mut pools = ShardPools::default();
        let ran = AtomicUsize::new(0);
        let caught = global.install(|| {
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                pools.map(&[0u64, 1, 2, 3], &[4, 3, 2, 1], |s, _| {
                    if s == 0 {
                        panic!("shard 0 fails");
                    }
                    ran.fetch_add(1, Ordering::SeqCst);
                })
            }))
        });
        let message = caught.expect_err("the shard's panic is the caller's");
        assert_eq!(message.downcast_ref::<&str>(), Some(&"shard 0 fails"));
        assert_eq!(
            ran.load(Ordering::SeqCst),
            3,
            "the other worker ran shards 1-3"
        );
        // The pools still work after a shard panicked.
        let again = global.install(|| pools.map(&[5, 6], &[1, 1], |_, &v| v * 2));
        assert_eq!(again, vec![10, 12]);
    }

    #[test]
    fn one_shard_keeps_the_callers_pool() {
        let global = two_threads();
        let mut pools = ShardPools::default();
        let out =
            global.install(|| pools.map(&[7], &[1], |_, &v| (v, rayon::current_num_threads())));
        assert_eq!(out, vec![(7, 2)]);
        assert!(pools.pools.is_empty(), "no pool made for a single shard");
    }
}
