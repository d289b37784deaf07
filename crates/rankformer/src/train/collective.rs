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
