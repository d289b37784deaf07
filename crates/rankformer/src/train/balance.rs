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
    use super::{balance, contiguous_share};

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
