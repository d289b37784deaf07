//! What data-parallel training needs from its transport: rank, size and element-wise sums
//! over every rank. One process is the trivial case; the CLI's MPI build supplies the real
//! one (`rankformer train --distributed` under `mpirun`).

/// A group of identical training processes ("ranks").
pub trait Collective {
    /// This process's index in `0..size()`.
    fn rank(&self) -> usize;
    /// Number of processes.
    fn size(&self) -> usize;
    /// Replaces `buf` on every rank with the element-wise sum over all ranks.
    fn sum_f32(&self, buf: &mut [f32]);
    /// Replaces `buf` on every rank with the element-wise sum over all ranks.
    fn sum_f64(&self, buf: &mut [f64]);
    /// Whether this rank writes files and reports progress (rank 0).
    fn is_root(&self) -> bool {
        self.rank() == 0
    }
}

/// One process: sums are the identity.
#[derive(Clone, Copy, Debug, Default)]
pub struct SingleProcess;

impl Collective for SingleProcess {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn sum_f32(&self, _buf: &mut [f32]) {}
    fn sum_f64(&self, _buf: &mut [f64]) {}
}

/// This rank's contiguous share of `0..n` items among `size` ranks (the first `n % size`
/// ranks take one more).
pub fn share(n: usize, rank: usize, size: usize) -> std::ops::Range<usize> {
    let (base, extra) = (n / size, n % size);
    let start = rank * base + rank.min(extra);
    start..start + base + usize::from(rank < extra)
}

#[cfg(test)]
mod tests {
    use super::share;

    #[test]
    fn shares_cover_every_item_once_in_order() {
        for n in 0..20 {
            for size in 1..6 {
                let all: Vec<usize> = (0..size).flat_map(|r| share(n, r, size)).collect();
                assert_eq!(all, (0..n).collect::<Vec<_>>(), "n {n} size {size}");
            }
        }
    }
}
