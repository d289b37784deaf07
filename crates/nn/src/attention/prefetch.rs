//! Software prefetch of the next work item's operands.
//!
//! A work item of the fused kernel is one batch item: its heads' rows of `q` (and `kv`, `dO`,
//! `O` in backward), a few kilobytes read with strides of one head (64 bytes at the model's
//! head width) inside rows of `heads · d_head`. At the decoder's shape (3 072 items of 12
//! keys) nothing of the next item is in cache when it starts, and each pair's first loads of
//! its key rows stall on memory (`perf annotate` of `scores_t` on an AVX2-only CPU: 44% of the
//! kernel's samples on the instructions after those loads). Asking for the next item's lines
//! while this one computes hides that latency; the caller skips items too large for half of
//! L1, which a prefetch would only evict. A prefetch changes no value: results are bit-for-bit
//! those without it.

use autograd::Float;

/// Bytes of a cache line on every x86_64 CPU the project meets.
const LINE: usize = 64;

/// Asks the CPU to bring every cache line of `data` towards the core. A hint only: no
/// architectural effect, no fault, nothing on other architectures.
#[inline]
pub fn slice<T: Float>(data: &[T]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        let bytes = std::mem::size_of_val(data);
        let base = data.as_ptr().cast::<i8>();
        let mut at = 0;
        while at < bytes {
            // SAFETY: `at < bytes`, so `base + at` points inside `data`'s allocation (the
            // pointer arithmetic stays in bounds); a prefetch never reads architecturally and
            // cannot fault, and SSE (which provides it) is part of every x86_64 CPU.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(base.add(at)) };
            at += LINE;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = data;
}

/// [`slice`] of `data[start..start + len]`, clipped to `data` (nothing when it starts past
/// the end): the next work item's block, which the last item does not have.
#[inline]
pub fn block<T: Float>(data: &[T], start: usize, len: usize) {
    if start < data.len() {
        slice(&data[start..data.len().min(start + len)]);
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn prefetch_of_any_block_is_harmless() {
        let data: Vec<f32> = (0..1000).map(|i| i as f32).collect();
        super::block(&data, 0, 1000);
        super::block(&data, 990, 64);
        super::block(&data, 1000, 8);
        super::block(&data, 5000, 8);
        super::slice::<f32>(&[]);
        assert_eq!(data[999], 999.0);
    }
}
