//! Data movement: permute, narrow, concat, index_select, gather, cumsum, where.

use crate::element::Float;
use crate::shape::{broadcast_strides, for_each_offset, numel, split_at_axis, strides};
use crate::tensor::Tensor;

/// Reorders dimensions: output dimension `i` is input dimension `perm[i]`.
///
/// # Panics
/// If `perm` is not a permutation of `0..rank`.
#[track_caller]
pub fn permute<T: Copy + Default>(x: &Tensor<T>, perm: &[usize]) -> Tensor<T> {
    let rank = x.rank();
    let mut seen = vec![false; rank];
    let valid = perm.len() == rank
        && perm
            .iter()
            .all(|&p| p < rank && !std::mem::replace(&mut seen[p], true));
    assert!(
        valid,
        "permute: {perm:?} is not a permutation of the axes of shape {:?}",
        x.shape()
    );
    if perm.iter().enumerate().all(|(i, &p)| i == p) {
        return x.clone();
    }
    let in_strides = strides(x.shape());
    let out_shape: Vec<usize> = perm.iter().map(|&p| x.shape()[p]).collect();
    let src_strides: Vec<usize> = perm.iter().map(|&p| in_strides[p]).collect();
    let out_strides = strides(&out_shape);
    let mut out = vec![T::default(); x.numel()];
    let src = x.data();
    for_each_offset(&out_shape, [&out_strides, &src_strides], |[o, i]| {
        out[o] = src[i]
    });
    Tensor::from_vec(out, &out_shape)
}

/// The inverse of a permutation.
pub fn inverse_permutation(perm: &[usize]) -> Vec<usize> {
    let mut inv = vec![0; perm.len()];
    for (i, &p) in perm.iter().enumerate() {
        inv[p] = i;
    }
    inv
}

/// Elements `start..start + len` along `axis`.
///
/// # Panics
/// If the range exceeds the axis.
#[track_caller]
pub fn narrow<T: Copy + Default>(
    x: &Tensor<T>,
    axis: usize,
    start: usize,
    len: usize,
) -> Tensor<T> {
    let shape = x.shape();
    assert!(
        start + len <= shape[axis],
        "narrow: range {start}..{} exceeds axis {axis} of shape {shape:?}",
        start + len
    );
    let (outer, full, inner) = split_at_axis(shape, axis);
    let mut out_shape = shape.to_vec();
    out_shape[axis] = len;
    let mut out = Vec::with_capacity(outer * len * inner);
    let src = x.data();
    for o in 0..outer {
        let base = (o * full + start) * inner;
        out.extend_from_slice(&src[base..base + len * inner]);
    }
    Tensor::from_vec(out, &out_shape)
}

/// Places `x` at `start` along `axis` inside zeros of length `full` (the adjoint of narrow).
pub fn pad_axis<T: Float>(x: &Tensor<T>, axis: usize, start: usize, full: usize) -> Tensor<T> {
    let (outer, len, inner) = split_at_axis(x.shape(), axis);
    let mut out_shape = x.shape().to_vec();
    out_shape[axis] = full;
    let mut out = vec![T::ZERO; outer * full * inner];
    let src = x.data();
    for o in 0..outer {
        let dst = (o * full + start) * inner;
        out[dst..dst + len * inner].copy_from_slice(&src[o * len * inner..(o + 1) * len * inner]);
    }
    Tensor::from_vec(out, &out_shape)
}

/// Joins tensors along `axis`; all other dimensions must agree.
///
/// # Panics
/// If the list is empty, ranks differ, or any non-axis dimension differs.
#[track_caller]
pub fn concat<T: Copy + Default>(parts: &[&Tensor<T>], axis: usize) -> Tensor<T> {
    assert!(!parts.is_empty(), "concat: no tensors to join");
    let first = parts[0].shape();
    assert!(
        axis < first.len(),
        "concat: axis {axis} out of range for shape {first:?}"
    );
    for p in parts {
        let s = p.shape();
        let same = s.len() == first.len()
            && s.iter()
                .zip(first)
                .enumerate()
                .all(|(i, (a, b))| i == axis || a == b);
        assert!(
            same,
            "concat: shape {s:?} does not match {first:?} off axis {axis}"
        );
    }
    let (outer, _, inner) = split_at_axis(first, axis);
    let total: usize = parts.iter().map(|p| p.shape()[axis]).sum();
    let mut out_shape = first.to_vec();
    out_shape[axis] = total;
    let mut out = Vec::with_capacity(numel(&out_shape));
    for o in 0..outer {
        for p in parts {
            let run = p.shape()[axis] * inner;
            out.extend_from_slice(&p.data()[o * run..(o + 1) * run]);
        }
    }
    Tensor::from_vec(out, &out_shape)
}

/// Picks entries `indices` along `axis` (repeats allowed).
///
/// # Panics
/// If an index is out of range.
#[track_caller]
pub fn index_select<T: Copy + Default>(x: &Tensor<T>, axis: usize, indices: &[usize]) -> Tensor<T> {
    let (outer, len, inner) = split_at_axis(x.shape(), axis);
    if let Some(&bad) = indices.iter().find(|&&i| i >= len) {
        panic!(
            "index_select: index {bad} out of range for axis {axis} of shape {:?}",
            x.shape()
        );
    }
    let mut out_shape = x.shape().to_vec();
    out_shape[axis] = indices.len();
    let mut out = Vec::with_capacity(outer * indices.len() * inner);
    let src = x.data();
    for o in 0..outer {
        for &i in indices {
            let base = (o * len + i) * inner;
            out.extend_from_slice(&src[base..base + inner]);
        }
    }
    Tensor::from_vec(out, &out_shape)
}

/// Adds the rows of `g` into zeros of length `len` along `axis` at `indices` (the adjoint of
/// index_select; repeated indices accumulate).
pub fn index_add<T: Float>(g: &Tensor<T>, axis: usize, indices: &[usize], len: usize) -> Tensor<T> {
    let (outer, picked, inner) = split_at_axis(g.shape(), axis);
    let mut out_shape = g.shape().to_vec();
    out_shape[axis] = len;
    let mut out = vec![T::ZERO; outer * len * inner];
    let src = g.data();
    for o in 0..outer {
        for (k, &i) in indices.iter().enumerate() {
            let s = (o * picked + k) * inner;
            let d = (o * len + i) * inner;
            out[d..d + inner]
                .iter_mut()
                .zip(&src[s..s + inner])
                .for_each(|(a, &b)| *a += b);
        }
    }
    Tensor::from_vec(out, &out_shape)
}

/// Flat source offset of each gathered element (PyTorch `gather` semantics): output element at
/// multi-index `p` reads input at `p` with coordinate `axis` replaced by `index[p]`.
#[track_caller]
fn gather_offsets(shape: &[usize], axis: usize, index: &Tensor<usize>) -> Vec<usize> {
    let is = index.shape();
    let ok = is.len() == shape.len()
        && is
            .iter()
            .zip(shape)
            .enumerate()
            .all(|(d, (&i, &s))| d == axis || i <= s);
    assert!(
        ok,
        "gather: index shape {is:?} does not fit input shape {shape:?} along axis {axis}"
    );
    let in_strides = strides(shape);
    let idx_strides = strides(is);
    let mut offsets = Vec::with_capacity(index.numel());
    for (flat, &i) in index.data().iter().enumerate() {
        assert!(
            i < shape[axis],
            "gather: index {i} out of range for axis {axis} of shape {shape:?}"
        );
        let mut off = 0;
        for d in 0..is.len() {
            let c = if d == axis {
                i
            } else {
                flat / idx_strides[d] % is[d]
            };
            off += c * in_strides[d];
        }
        offsets.push(off);
    }
    offsets
}

/// `out[p] = x[p with axis coordinate index[p]]`; the output has the index's shape.
///
/// # Panics
/// If ranks differ, a non-axis dimension of the index exceeds the input's, or an index is out
/// of range.
#[track_caller]
pub fn gather<T: Copy + Default>(x: &Tensor<T>, axis: usize, index: &Tensor<usize>) -> Tensor<T> {
    let offsets = gather_offsets(x.shape(), axis, index);
    let src = x.data();
    Tensor::from_vec(offsets.iter().map(|&o| src[o]).collect(), index.shape())
}

/// The adjoint of gather: adds `g` into zeros of `shape` at the gathered positions.
pub fn scatter_add<T: Float>(
    g: &Tensor<T>,
    axis: usize,
    index: &Tensor<usize>,
    shape: &[usize],
) -> Tensor<T> {
    let offsets = gather_offsets(shape, axis, index);
    let mut out = vec![T::ZERO; numel(shape)];
    for (&o, &v) in offsets.iter().zip(g.data()) {
        out[o] += v;
    }
    Tensor::from_vec(out, shape)
}

/// Inclusive cumulative sum along `axis`; `reverse` sums from the end (the adjoint).
pub fn cumsum<T: Float>(x: &Tensor<T>, axis: usize, reverse: bool) -> Tensor<T> {
    let (outer, len, inner) = split_at_axis(x.shape(), axis);
    let mut out = x.data().to_vec();
    for o in 0..outer {
        for i in 0..inner {
            let at = |j: usize| (o * len + j) * inner + i;
            let mut acc = T::ZERO;
            for step in 0..len {
                let j = if reverse { len - 1 - step } else { step };
                acc += out[at(j)];
                out[at(j)] = acc;
            }
        }
    }
    Tensor::from_vec(out, x.shape())
}

/// Elementwise `cond ? a : b` with all three broadcast to `shape`.
pub fn select<T: Float>(
    cond: &Tensor<bool>,
    a: &Tensor<T>,
    b: &Tensor<T>,
    shape: &[usize],
) -> Tensor<T> {
    let out_strides = strides(shape);
    let sc = broadcast_strides(cond.shape(), shape);
    let sa = broadcast_strides(a.shape(), shape);
    let sb = broadcast_strides(b.shape(), shape);
    let mut out = vec![T::ZERO; numel(shape)];
    let (c, xa, xb) = (cond.data(), a.data(), b.data());
    for_each_offset(shape, [&out_strides, &sc, &sa, &sb], |[o, ic, ia, ib]| {
        out[o] = if c[ic] { xa[ia] } else { xb[ib] };
    });
    Tensor::from_vec(out, shape)
}

/// Keeps `g` where `cond == keep` and zeroes it elsewhere (`cond` broadcast to `g`'s shape).
pub fn mask_grad<T: Float>(cond: &Tensor<bool>, g: &Tensor<T>, keep: bool) -> Tensor<T> {
    let zero = Tensor::scalar(T::ZERO);
    if keep {
        select(cond, g, &zero, g.shape())
    } else {
        select(cond, &zero, g, g.shape())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn permute_moves_axes() {
        let x = Tensor::<f32>::from_fn(&[2, 3, 4], |i| i as f32);
        let y = permute(&x, &[2, 0, 1]);
        assert_eq!(y.shape(), &[4, 2, 3]);
        assert_eq!(y.at(&[3, 1, 2]), x.at(&[1, 2, 3]));
        assert_eq!(permute(&y, &inverse_permutation(&[2, 0, 1])), x);
    }

    #[test]
    fn narrow_concat_round_trip() {
        let x = Tensor::<f64>::from_fn(&[2, 5, 3], |i| i as f64);
        let a = narrow(&x, 1, 0, 2);
        let b = narrow(&x, 1, 2, 3);
        assert_eq!(concat(&[&a, &b], 1), x);
        let p = pad_axis(&b, 1, 2, 5);
        assert_eq!(p.at(&[1, 4, 2]), x.at(&[1, 4, 2]));
        assert_eq!(p.at(&[1, 1, 2]), 0.0);
    }

    #[test]
    fn gather_picks_along_axis() {
        let x = Tensor::<f64>::from_fn(&[2, 3], |i| i as f64);
        let idx = Tensor::from_vec(vec![2, 0, 1, 1], &[2, 2]);
        assert_eq!(gather(&x, 1, &idx).data(), &[2.0, 0.0, 4.0, 4.0]);
        let back = scatter_add(&Tensor::<f64>::ones(&[2, 2]), 1, &idx, &[2, 3]);
        assert_eq!(back.data(), &[1.0, 0.0, 1.0, 0.0, 2.0, 0.0]);
    }

    #[test]
    fn cumsum_both_directions() {
        let x = Tensor::<f64>::from_vec(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &[2, 3]);
        assert_eq!(
            cumsum(&x, 1, false).data(),
            &[1.0, 3.0, 6.0, 4.0, 9.0, 15.0]
        );
        assert_eq!(cumsum(&x, 0, true).data(), &[5.0, 7.0, 9.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    #[should_panic(expected = "index_select: index 3 out of range for axis 0 of shape [3, 2]")]
    fn index_select_out_of_range_names_shape() {
        index_select(&Tensor::<f32>::zeros(&[3, 2]), 0, &[0, 3]);
    }
}
