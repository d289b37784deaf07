//! How a data-parallel group splits work: an estimate of what a window costs to train on,
//! and deterministic assignments of windows to ranks that even out those costs. Every rank
//! computes the same assignment from the same numbers, so no message is needed to agree.

use crate::config::ModelConfig;
use trajdata::window::Window;

/// Estimated work of one window, in token-layer units: the encoder (and the ranker's
/// context) processes `agents × obs` tokens per layer, the decoder `targets × K × pred`
/// tokens per layer. `max_agents` is the training cap on context agents (targets are never
/// dropped), as in [`trajdata::batch::batch`].
pub fn window_cost(window: &Window, model: &ModelConfig, max_agents: Option<usize>) -> u64 {
    let targets = window.targets().count();
    let agents = max_agents.map_or(window.agents.len(), |cap| {
        window.agents.len().min(cap.max(targets))
    });
    let context_layers = model.enc_layers + 2;
    let encoder = agents * model.obs * context_layers;
    let decoder = targets * model.k * (model.pred * model.dec_layers + 1);
    (encoder + decoder) as u64
}

/// What one window brings to a shard: the agents it is padded over (after the training cap
/// on context agents, as in [`window_cost`]) and its targets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WindowSize {
    /// Context agents (the encoder's and spatial attention's slots before padding).
    pub agents: usize,
    /// Target agents (what the decoder and the ranker run on).
    pub targets: usize,
}

impl WindowSize {
    /// The sizes of `window` with the training cap `max_agents` (targets are never dropped).
    pub fn of(window: &Window, max_agents: Option<usize>) -> Self {
        let targets = window.targets().count();
        let agents = max_agents.map_or(window.agents.len(), |cap| {
            window.agents.len().min(cap.max(targets))
        });
        Self { agents, targets }
    }
}

/// Estimated time of one shard's forward and backward, in units of 0.1 µs of one thread
/// of the CPU it was fitted on. A shard is one batch: every window's encoder runs on as
/// many slots as the shard's largest window has agents (padding), its spatial attention on
/// that many squared pairs a frame and layer, the decoder and ranker on the targets only,
/// and each shard pays a fixed cost (its own input, tape and backward). The weights are a
/// least-squares fit of the measured time of 2322 one-window shards of zara1 with the
/// reference config on one thread (AMD EPYC, Zen 3; R² 0.96; `docs/benchmarks.md`,
/// session 27): 157 µs a padded agent, 5.4 µs a padded pair, 216 µs a target, 1.03 ms a
/// shard, scaled with the config's frames, layers and K.
pub fn shard_cost(sizes: &[WindowSize], model: &ModelConfig) -> u64 {
    let n = sizes.len() as f64;
    let padded = sizes.iter().map(|s| s.agents).max().unwrap_or(0) as f64;
    let targets: usize = sizes.iter().map(|s| s.targets).sum();
    let obs = model.obs as f64;
    // Per unit of the reference config's (obs 8, 2 + 2 encoder layers, K 6, pred 12, 2
    // decoder layers): 157 µs / (8 · 4), 5.4 µs / (8 · 2), 216 µs / (6 · 25).
    let agent_unit = obs * (model.enc_layers + 2) as f64;
    let pair_unit = obs * model.enc_layers as f64;
    let target_unit = (model.k * (model.pred * model.dec_layers + 1)) as f64;
    let tenths = n * padded * agent_unit * 49.1
        + n * padded * padded * pair_unit * 3.39
        + targets as f64 * target_unit * 14.4
        + 10_300.0;
    tenths.round() as u64
}

/// Cuts items of the given sizes into at most `count` shards whose estimated times
/// ([`shard_cost`], padding included) are even: the items in order of agents (most first,
/// ties in item order), each to the shard it makes the cheapest afterwards (ties to the
/// lower shard). The largest windows open the shards and the smaller ones fill them in, so
/// a shard's padding stays small. Returns each item's shard. Deterministic: the same sizes
/// give the same shards whatever runs them.
pub fn padded_shards(sizes: &[WindowSize], count: usize, model: &ModelConfig) -> Vec<usize> {
    assert!(count > 0, "padded_shards: at least one shard");
    let mut order: Vec<usize> = (0..sizes.len()).collect();
    order.sort_by_key(|&i| (std::cmp::Reverse(sizes[i].agents), i));
    let mut members: Vec<Vec<WindowSize>> = vec![Vec::new(); count.min(sizes.len()).max(1)];
    let mut shard_of = vec![0usize; sizes.len()];
    for i in order {
        let after = |m: &Vec<WindowSize>| {
            let mut with = m.clone();
            with.push(sizes[i]);
            shard_cost(&with, model)
        };
        let s = (0..members.len())
            .min_by_key(|&s| (after(&members[s]), s))
            .expect("at least one shard");
        members[s].push(sizes[i]);
        shard_of[i] = s;
    }
    shard_of
}

/// Assigns items with the given costs to `size` ranks, the costliest first to the rank with
/// the least work so far (ties to the lower rank, equal costs in item order): returns each
/// item's rank. With one rank every item goes to rank 0.
pub fn balance(costs: &[u64], size: usize) -> Vec<usize> {
    assert!(size > 0, "balance: a group has at least one rank");
    let mut order: Vec<usize> = (0..costs.len()).collect();
    order.sort_by_key(|&i| (std::cmp::Reverse(costs[i]), i));
    let mut load = vec![0u64; size];
    let mut rank_of = vec![0usize; costs.len()];
    for i in order {
        let r = (0..size).min_by_key(|&r| (load[r], r)).expect("size > 0");
        load[r] += costs[i];
        rank_of[i] = r;
    }
    rank_of
}

/// This rank's contiguous run of items, cut so that each rank's total cost is as close to
/// `total / size` as item boundaries allow (an item goes to the rank its cost midpoint falls
/// in). Ranks' runs cover every item once, in order.
pub fn contiguous_share(costs: &[u64], rank: usize, size: usize) -> std::ops::Range<usize> {
    assert!(rank < size, "contiguous_share: rank {rank} of {size}");
    let total: u128 = costs.iter().map(|&c| u128::from(c)).sum();
    let mut before = 0u128;
    let owner: Vec<usize> = costs
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            let c = u128::from(c);
            let r = if total == 0 {
                // No cost information: split by count.
                i * size / costs.len()
            } else {
                ((2 * before + c) * size as u128 / (2 * total)) as usize
            };
            before += c;
            r.min(size - 1)
        })
        .collect();
    let start = owner.partition_point(|&r| r < rank);
    let end = owner.partition_point(|&r| r <= rank);
    start..end
}

#[cfg(test)]
mod tests {
    use super::{WindowSize, balance, contiguous_share, padded_shards, shard_cost};
    use crate::config::ModelConfig;

    fn size(agents: usize, targets: usize) -> WindowSize {
        WindowSize { agents, targets }
    }

    #[test]
    fn a_shard_costs_its_padding_and_its_fixed_part() {
        let m = ModelConfig::default();
        let (big, small) = (size(30, 10), size(4, 2));
        // A small window beside a big one is padded to the big one's agents.
        let together = shard_cost(&[big, small], &m);
        let padded_small = shard_cost(&[big, size(30, 2)], &m);
        assert_eq!(together, padded_small);
        // Two shards pay the fixed part twice; one shard of two small windows less than
        // the two alone.
        let alone = shard_cost(&[small], &m);
        assert!(shard_cost(&[small, small], &m) < 2 * alone);
        assert!(shard_cost(&[], &m) > 0, "the fixed part");
        // More agents, more pairs, more targets: dearer.
        assert!(shard_cost(&[size(5, 2)], &m) > alone);
        assert!(shard_cost(&[size(4, 3)], &m) > alone);
    }

    #[test]
    fn padded_shards_open_with_the_largest_windows_and_even_out() {
        let m = ModelConfig::default();
        // One crowded window and seven small ones, two shards: the crowd alone against the
        // rest would be uneven in count but even in time; every shard is used and the
        // costliest shard is no dearer than the crowd with a small window added.
        let sizes = [
            size(3, 2),
            size(32, 20),
            size(4, 3),
            size(3, 1),
            size(5, 2),
            size(4, 4),
            size(2, 2),
            size(6, 3),
        ];
        let shard_of = padded_shards(&sizes, 2, &m);
        assert_eq!(shard_of.len(), sizes.len());
        assert_eq!(shard_of[1], 0, "the largest window opens shard 0");
        let members = |s: usize| -> Vec<WindowSize> {
            (0..sizes.len())
                .filter(|&i| shard_of[i] == s)
                .map(|i| sizes[i])
                .collect()
        };
        let (a, b) = (members(0), members(1));
        assert_eq!(a.len() + b.len(), sizes.len());
        assert!(!a.is_empty() && !b.is_empty());
        let worst = shard_cost(&a, &m).max(shard_cost(&b, &m));
        assert!(
            worst <= shard_cost(&[sizes[1], sizes[0]], &m),
            "{a:?} | {b:?}"
        );
        // Deterministic, and as many shards as items at most.
        assert_eq!(padded_shards(&sizes, 2, &m), shard_of);
        let each = padded_shards(&sizes[..3], 5, &m);
        let mut sorted = each.clone();
        sorted.sort();
        assert_eq!(sorted, vec![0, 1, 2]);
        assert_eq!(padded_shards(&sizes, 1, &m), vec![0; sizes.len()]);
        assert!(padded_shards(&[], 3, &m).is_empty());
    }

    #[test]
    fn balance_evens_out_unequal_windows() {
        // One big window and several small ones: the big one alone on a rank.
        let costs = [10, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1];
        let ranks = balance(&costs, 2);
        let load = |r| -> u64 {
            (0..costs.len())
                .filter(|&i| ranks[i] == r)
                .map(|i| costs[i])
                .sum()
        };
        assert_eq!((load(0), load(1)), (10, 10));
        assert_eq!(ranks[0], 0);
        assert_eq!(balance(&costs, 1), vec![0; costs.len()]);
        // More ranks than items: the extra ranks get nothing.
        assert_eq!(balance(&[3, 2], 4), vec![0, 1]);
    }

    #[test]
    fn balance_bounds_the_largest_load() {
        // Greedy largest-first is within 4/3 of the optimum; check against a simple bound.
        let costs: Vec<u64> = (0..40).map(|i| (i * 37 % 23 + 1) as u64).collect();
        for size in 1..6 {
            let ranks = balance(&costs, size);
            let mut load = vec![0u64; size];
            for (i, &r) in ranks.iter().enumerate() {
                load[r] += costs[i];
            }
            let total: u64 = costs.iter().sum();
            let max = *load.iter().max().unwrap();
            let bound = total.div_ceil(size as u64) + costs.iter().max().unwrap();
            assert!(max <= bound, "size {size}: {load:?}");
        }
    }

    #[test]
    fn contiguous_shares_cover_every_item_once_in_order() {
        for n in 0..20u64 {
            let costs: Vec<u64> = (0..n).map(|i| i % 5 + (i * 7) % 3).collect();
            for size in 1..6 {
                let all: Vec<usize> = (0..size)
                    .flat_map(|r| contiguous_share(&costs, r, size))
                    .collect();
                assert_eq!(
                    all,
                    (0..n as usize).collect::<Vec<_>>(),
                    "n {n} size {size}"
                );
            }
        }
    }

    #[test]
    fn contiguous_shares_follow_cost_not_count() {
        // Costs 9,1,1,1,...: the first rank takes only the heavy item.
        let costs = [9, 1, 1, 1, 1, 1, 1, 1, 1, 1];
        assert_eq!(contiguous_share(&costs, 0, 2), 0..1);
        assert_eq!(contiguous_share(&costs, 1, 2), 1..10);
        // Equal costs split by count.
        assert_eq!(contiguous_share(&[1; 6], 1, 3), 2..4);
    }
}
