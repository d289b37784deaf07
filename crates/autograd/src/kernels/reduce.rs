//! Reductions over axes, their inverse (broadcasting back) and arg-extrema.

use rayon::prelude::*;

use super::{PARALLEL_CHUNK, PARALLEL_MIN_ELEMENTS};
use crate::element::Float;
use crate::shape::{broadcast_strides, broadcasts_to, for_each_offset, numel, strides};
use crate::tensor::Tensor;

/// Sorts, deduplicates and range-checks a list of possibly negative axes.
///
/// # Panics
/// If an axis is out of range; the message names `op`.
#[track_caller]
pub fn normalize_axes(op: &str, axes: &[isize], rank: usize) -> Vec<usize> {
    let mut out: Vec<usize> = axes
        .iter()
        .map(|&a| crate::shape::normalize_axis(op, a, rank))
        .collect();
    out.sort_unstable();
    out.dedup();
    out
}

/// Sum of a slice with eight independent accumulators (vectorisable, deterministic, and more
/// accurate than one running sum).
pub fn sum_slice<T: Float>(x: &[T]) -> T {
    let mut acc = [T::ZERO; 8];
    let mut chunks = x.chunks_exact(8);
    for c in &mut chunks {
        // A fixed-size lane array: no bounds checks, so the eight lanes vectorise.
        let c: &[T; 8] = c.try_into().expect("chunks_exact(8) yields 8 values");
        for l in 0..8 {
            acc[l] += c[l];
        }
    }
    let tail: T = chunks.remainder().iter().copied().sum();
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// Sum of a long slice: fixed-size chunks summed in parallel, combined in order, so the result
/// does not depend on the thread count.
fn sum_long_run<T: Float>(x: &[T]) -> T {
    let partial: Vec<T> = x.par_chunks(PARALLEL_CHUNK).map(sum_slice).collect();
    sum_slice(&partial)
}

/// The shape after reducing `axes` (kept as size-1 dimensions).
pub fn keepdim_shape(shape: &[usize], axes: &[usize]) -> Vec<usize> {
    shape
        .iter()
        .enumerate()
        .map(|(i, &d)| if axes.contains(&i) { 1 } else { d })
        .collect()
}

/// The shape after reducing `axes`, with or without the reduced dimensions.
pub fn reduced_shape(shape: &[usize], axes: &[usize], keepdim: bool) -> Vec<usize> {
    if keepdim {
        keepdim_shape(shape, axes)
    } else {
        shape
            .iter()
            .enumerate()
            .filter(|(i, _)| !axes.contains(i))
            .map(|(_, &d)| d)
            .collect()
    }
}

/// Sums over the given (normalised, sorted) axes; the result has the keepdim shape.
pub fn sum_axes<T: Float>(x: &Tensor<T>, axes: &[usize]) -> Tensor<T> {
    let shape = x.shape();
    let out_shape = keepdim_shape(shape, axes);
    let rank = shape.len();
    let src = x.data();
    if axes.is_empty() {
        return x.reshape(&out_shape);
    }
    // Reducing a suffix of axes: every output is the sum of one contiguous run.
    let first = axes[0];
    if axes.iter().copied().eq(first..rank) {
        let run = numel(&shape[first..]);
        let out: Vec<T> = if run == 0 {
            vec![T::ZERO; numel(&out_shape)]
        } else if run >= PARALLEL_MIN_ELEMENTS {
            src.chunks(run).map(sum_long_run).collect()
        } else if src.len() >= PARALLEL_MIN_ELEMENTS {
            src.par_chunks(run).map(sum_slice).collect()
        } else {
            src.chunks(run).map(sum_slice).collect()
        };
        return Tensor::from_vec(out, &out_shape);
    }
    // Reducing a prefix of axes: add rows of the trailing block together.
    let last = *axes.last().unwrap();
    if axes.iter().copied().eq(0..=last) {
        let block = numel(&shape[last + 1..]);
        let mut out = vec![T::ZERO; block];
        if block > 0 {
            for row in src.chunks(block) {
                out.iter_mut().zip(row).for_each(|(o, &v)| *o += v);
            }
        }
        return Tensor::from_vec(out, &out_shape);
    }
    let mut out = vec![T::ZERO; numel(&out_shape)];
    let out_strides = broadcast_strides(&out_shape, shape);
    let in_strides = strides(shape);
    for_each_offset(shape, [&in_strides, &out_strides], |[i, o]| {
        out[o] += src[i]
    });
    Tensor::from_vec(out, &out_shape)
}

/// Sums a tensor down to a shape that broadcasts to it (the adjoint of broadcasting).
///
/// # Panics
/// If `target` does not broadcast to the tensor's shape.
#[track_caller]
pub fn sum_to_shape<T: Float>(x: &Tensor<T>, target: &[usize]) -> Tensor<T> {
    if x.shape() == target {
        return x.clone();
    }
    assert!(
        broadcasts_to(target, x.shape()),
        "sum_to_shape: shape {target:?} does not broadcast to {:?}",
        x.shape()
    );
    let offset = x.rank() - target.len();
    let axes: Vec<usize> = (0..x.rank())
        .filter(|&i| i < offset || (target[i - offset] == 1 && x.shape()[i] != 1))
        .collect();
    sum_axes(x, &axes).reshape(target)
}

/// Materialises a tensor broadcast to a larger shape.
///
/// # Panics
/// If the shape does not broadcast to `target`.
#[track_caller]
pub fn broadcast_to<T: Float>(x: &Tensor<T>, target: &[usize]) -> Tensor<T> {
    if x.shape() == target {
        return x.clone();
    }
    assert!(
        broadcasts_to(x.shape(), target),
        "broadcast_to: shape {:?} does not broadcast to {target:?}",
        x.shape()
    );
    if x.numel() == 1 {
        return Tensor::full(target, x.data()[0]);
    }
    let src_strides = broadcast_strides(x.shape(), target);
    let rank = target.len();
    let inner = target[rank - 1];
    let inner_stride = src_strides[rank - 1];
    let out_strides = strides(target);
    let mut out = vec![T::ZERO; numel(target)];
    let src = x.data();
    if inner > 0 {
        for (r, row) in out.chunks_mut(inner).enumerate() {
            let flat = r * inner;
            let mut off = 0;
            for d in 0..rank - 1 {
                off += flat / out_strides[d] % target[d] * src_strides[d];
            }
            if inner_stride == 0 {
                row.fill(src[off]);
            } else {
                row.copy_from_slice(&src[off..off + inner]);
            }
        }
    }
    Tensor::from_vec(out, target)
}

/// Which extremum a reduction looks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Extremum {
    /// The largest element.
    Max,
    /// The smallest element.
    Min,
}

/// The extremum over the given axes (keepdim shape) and, per output element, the flat input
/// index where it was found (the first one on ties).
pub fn extremum_axes<T: Float>(
    x: &Tensor<T>,
    axes: &[usize],
    which: Extremum,
) -> (Tensor<T>, Vec<usize>) {
    let shape = x.shape();
    let out_shape = keepdim_shape(shape, axes);
    let n_out = numel(&out_shape);
    let start = match which {
        Extremum::Max => T::NEG_INFINITY,
        Extremum::Min => T::INFINITY,
    };
    let mut best = vec![start; n_out];
    let mut arg = vec![usize::MAX; n_out];
    let out_strides = broadcast_strides(&out_shape, shape);
    let in_strides = strides(shape);
    let src = x.data();
    for_each_offset(shape, [&in_strides, &out_strides], |[i, o]| {
        let v = src[i];
        let better = match which {
            Extremum::Max => v > best[o],
            Extremum::Min => v < best[o],
        };
        if better || arg[o] == usize::MAX {
            best[o] = v;
            arg[o] = i;
        }
    });
    (Tensor::from_vec(best, &out_shape), arg)
}

/// Index of the extremum along one axis (the axis removed from the shape).
pub fn arg_extremum<T: Float>(x: &Tensor<T>, axis: usize, which: Extremum) -> Tensor<usize> {
    let (_, flat) = extremum_axes(x, &[axis], which);
    let stride = strides(x.shape())[axis];
    let len = x.shape()[axis];
    let idx: Vec<usize> = flat.into_iter().map(|f| f / stride % len).collect();
    Tensor::from_vec(idx, &reduced_shape(x.shape(), &[axis], false))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_over_any_axes() {
        let x = Tensor::<f64>::from_fn(&[2, 3, 4], |i| i as f64);
        let middle = sum_axes(&x, &[1]);
        assert_eq!(middle.shape(), &[2, 1, 4]);
        assert_eq!(middle.at(&[1, 0, 2]), 14.0 + 18.0 + 22.0);
        assert_eq!(
            sum_axes(&x, &[0, 1, 2]).item(),
            (0..24).sum::<usize>() as f64
        );
        assert_eq!(sum_axes(&x, &[0]).at(&[0, 2, 3]), 11.0 + 23.0);
        assert_eq!(
            sum_axes(&x, &[1, 2]).at(&[1, 0, 0]),
            (12..24).sum::<usize>() as f64
        );
        assert_eq!(
            sum_axes(&x, &[0, 2]).at(&[0, 1, 0]),
            (4..8).chain(16..20).sum::<usize>() as f64
        );
    }

    #[test]
    fn sum_to_shape_undoes_broadcast() {
        let g = Tensor::<f64>::ones(&[5, 2, 3]);
        let s = sum_to_shape(&g, &[2, 1]);
        assert_eq!(s.shape(), &[2, 1]);
        assert_eq!(s.data(), &[15.0, 15.0]);
    }

    #[test]
    fn argmax_takes_first_tie() {
        let x = Tensor::<f32>::from_vec(vec![1.0, 3.0, 3.0, 0.0, -1.0, -2.0], &[2, 3]);
        assert_eq!(arg_extremum(&x, 1, Extremum::Max).data(), &[1, 0]);
        assert_eq!(arg_extremum(&x, 1, Extremum::Min).data(), &[0, 2]);
        assert_eq!(arg_extremum(&x, 0, Extremum::Max).data(), &[0, 0, 0]);
        assert_eq!(arg_extremum(&x, 0, Extremum::Min).data(), &[1, 1, 1]);
    }
}
