//! Data movement: permute, narrow, concat, index_select, gather, cumsum, where.

use rayon::prelude::*;

use crate::element::Float;
use crate::kernels::PARALLEL_MIN_ELEMENTS;
use crate::shape::{broadcast_strides, for_each_offset, numel, split_at_axis, strides};
use crate::tensor::Tensor;

/// Reorders dimensions: output dimension `i` is input dimension `perm[i]`.
///
/// # Panics
/// If `perm` is not a permutation of `0..rank`.
#[track_caller]
pub fn permute<T: Copy + Default + Send + Sync>(x: &Tensor<T>, perm: &[usize]) -> Tensor<T> {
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
    let out_shape: Vec<usize> = perm.iter().map(|&p| x.shape()[p]).collect();
    let src = x.data();
    let (shape, perm) = collapsed(x.shape(), perm);
    if perm.len() <= 1 || src.is_empty() {
        // Only axes of length 1 moved, or there is no element: the same elements in order.
        return Tensor::from_vec(src.to_vec(), &out_shape);
    }
    let in_strides = strides(&shape);
    let moved: Vec<usize> = perm.iter().map(|&p| shape[p]).collect();
    let src_strides: Vec<usize> = perm.iter().map(|&p| in_strides[p]).collect();
    let rank = moved.len();
    let (row, step) = (moved[rank - 1], src_strides[rank - 1]);
    // One output row at a time: a contiguous run of the source when the last axis stays
    // last, else a gather at the source stride of the output's last axis.
    let gather = |base: usize| src[base..].iter().step_by(step).take(row).copied();
    if x.numel() >= PARALLEL_MIN_ELEMENTS && rayon::current_num_threads() > 1 {
        let mut bases = Vec::with_capacity(x.numel() / row);
        for_each_offset(&moved[..rank - 1], [&src_strides[..rank - 1]], |[base]| {
            bases.push(base)
        });
        let mut out = vec![T::default(); x.numel()];
        out.par_chunks_mut(row)
            .zip(&bases)
            .for_each(|(dst, &base)| dst.iter_mut().zip(gather(base)).for_each(|(d, v)| *d = v));
        return Tensor::from_vec(out, &out_shape);
    }
    let mut out = Vec::with_capacity(x.numel());
    for_each_offset(&moved[..rank - 1], [&src_strides[..rank - 1]], |[base]| {
        if step == 1 {
            out.extend_from_slice(&src[base..base + row]);
        } else {
            out.extend(gather(base));
        }
    });
    Tensor::from_vec(out, &out_shape)
}

/// The same permutation on fewer axes: axes of length 1 dropped, and every run of output
/// axes that are consecutive source axes merged into one. Returns the collapsed source
/// shape and the permutation of its axes (output axis `i` is collapsed source axis
/// `perm[i]`).
fn collapsed(shape: &[usize], perm: &[usize]) -> (Vec<usize>, Vec<usize>) {
    let mut renumbered = vec![usize::MAX; shape.len()];
    let mut kept_shape = Vec::with_capacity(shape.len());
    for (axis, &n) in shape.iter().enumerate() {
        if n != 1 {
            renumbered[axis] = kept_shape.len();
            kept_shape.push(n);
        }
    }
    // Runs of consecutive source axes, in output order: (first axis, length product, last).
    let mut runs: Vec<(usize, usize, usize)> = Vec::new();
    for a in perm
        .iter()
        .map(|&p| renumbered[p])
        .filter(|&a| a != usize::MAX)
    {
        match runs.last_mut() {
            Some((_, len, last)) if *last + 1 == a => {
                *len *= kept_shape[a];
                *last = a;
            }
            _ => runs.push((a, kept_shape[a], a)),
        }
    }
    let mut by_source: Vec<usize> = (0..runs.len()).collect();
    by_source.sort_by_key(|&r| runs[r].0);
    let mut position = vec![0; runs.len()];
    for (j, &r) in by_source.iter().enumerate() {
        position[r] = j;
    }
    (by_source.iter().map(|&r| runs[r].1).collect(), position)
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

    /// Element by element from the definition: output index `o` reads the source at the
    /// index whose axis `perm[i]` is `o[i]`.
    fn permuted_naively(x: &Tensor<f64>, perm: &[usize]) -> Tensor<f64> {
        let out_shape: Vec<usize> = perm.iter().map(|&p| x.shape()[p]).collect();
        let out_strides = strides(&out_shape);
        Tensor::from_fn(&out_shape, |flat| {
            let mut index = vec![0; perm.len()];
            for (i, &p) in perm.iter().enumerate() {
                index[p] = flat / out_strides[i] % out_shape[i];
            }
            x.at(&index)
        })
    }

    proptest::proptest! {
        /// The collapsed walk gives every element where the definition puts it, for shapes
        /// with axes of length 1 and 0 and any permutation.
        #[test]
        fn permute_agrees_with_the_definition(
            shape in proptest::collection::vec(0usize..5, 0..6),
            keys in proptest::collection::vec(0u32..1000, 6),
        ) {
            let x = Tensor::<f64>::from_fn(&shape, |i| i as f64 + 0.5);
            let mut perm: Vec<usize> = (0..shape.len()).collect();
            perm.sort_by_key(|&a| (keys[a], a));
            let got = permute(&x, &perm);
            let want = permuted_naively(&x, &perm);
            proptest::prop_assert_eq!(got.shape(), want.shape());
            proptest::prop_assert_eq!(got.data(), want.data());
        }
    }

    /// Above the parallel threshold, rows are filled on the pool: the same elements.
    #[test]
    fn a_large_permute_on_two_threads_agrees_with_the_definition() {
        let x = Tensor::<f64>::from_fn(&[16, 20, 30, 4], |i| i as f64);
        assert!(x.numel() >= PARALLEL_MIN_ELEMENTS);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        for perm in [[0, 3, 1, 2], [2, 1, 0, 3], [3, 2, 1, 0]] {
            let got = pool.install(|| permute(&x, &perm));
            assert_eq!(got, permuted_naively(&x, &perm), "{perm:?}");
        }
    }

    #[test]
    fn collapsing_merges_runs_and_drops_unit_axes() {
        // The spatial bias's [S·T, N, N, H] → [S·T, H, N, N] is a batch of transposes.
        assert_eq!(
            collapsed(&[64, 54, 54, 4], &[0, 3, 1, 2]),
            (vec![64, 2916, 4], vec![0, 2, 1])
        );
        assert_eq!(collapsed(&[3, 1, 5], &[1, 2, 0]), (vec![3, 5], vec![1, 0]));
        assert_eq!(collapsed(&[1, 1], &[1, 0]), (vec![], vec![]));
    }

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
