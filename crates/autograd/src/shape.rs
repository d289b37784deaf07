//! Shapes, strides and NumPy broadcasting rules.

/// Number of elements of a shape (1 for a scalar, the empty shape).
#[inline]
pub fn numel(shape: &[usize]) -> usize {
    shape.iter().product()
}

/// Row-major (C order) strides of a contiguous tensor of this shape.
pub fn strides(shape: &[usize]) -> Vec<usize> {
    let mut strides = vec![0; shape.len()];
    let mut acc = 1;
    for (s, &d) in strides.iter_mut().zip(shape).rev() {
        *s = acc;
        acc *= d;
    }
    strides
}

/// The broadcast shape of two shapes under NumPy rules, or `None` if they are incompatible.
///
/// Shapes are aligned at their trailing dimensions; a dimension of 1 stretches to match.
pub fn broadcast_shapes(a: &[usize], b: &[usize]) -> Option<Vec<usize>> {
    let rank = a.len().max(b.len());
    let mut out = vec![0; rank];
    for (i, o) in out.iter_mut().enumerate() {
        let da = dim_from_right(a, rank - 1 - i);
        let db = dim_from_right(b, rank - 1 - i);
        *o = match (da, db) {
            (x, y) if x == y => x,
            (1, y) => y,
            (x, 1) => x,
            _ => return None,
        };
    }
    Some(out)
}

/// The dimension `k` places from the right (1 beyond the rank).
#[inline]
fn dim_from_right(shape: &[usize], k: usize) -> usize {
    if k < shape.len() {
        shape[shape.len() - 1 - k]
    } else {
        1
    }
}

/// Strides for reading a tensor of shape `from` as if broadcast to shape `to`:
/// broadcast dimensions get stride 0. `to` must be a valid broadcast target of `from`.
pub fn broadcast_strides(from: &[usize], to: &[usize]) -> Vec<usize> {
    let own = strides(from);
    let offset = to.len() - from.len();
    (0..to.len())
        .map(|i| {
            if i < offset || from[i - offset] == 1 && to[i] != 1 {
                0
            } else {
                own[i - offset]
            }
        })
        .collect()
}

/// Whether `from` broadcasts to `to` under NumPy rules.
pub fn broadcasts_to(from: &[usize], to: &[usize]) -> bool {
    from.len() <= to.len() && broadcast_shapes(from, to).as_deref() == Some(to)
}

/// Resolves a possibly negative axis against a rank, panicking with the op's name if it is out
/// of range.
///
/// # Panics
/// If `axis` is not in `-rank..rank`.
#[track_caller]
pub fn normalize_axis(op: &str, axis: isize, rank: usize) -> usize {
    let r = rank as isize;
    assert!(
        (-r..r).contains(&axis),
        "{op}: axis {axis} is out of range for a tensor of rank {rank}"
    );
    if axis < 0 {
        (axis + r) as usize
    } else {
        axis as usize
    }
}

/// Splits a shape around one axis into `(outer, axis_len, inner)` element counts.
pub fn split_at_axis(shape: &[usize], axis: usize) -> (usize, usize, usize) {
    (
        numel(&shape[..axis]),
        shape[axis],
        numel(&shape[axis + 1..]),
    )
}

/// Walks every multi-index of `shape` in row-major order, calling `f` with the flat offsets
/// that each of several stride sets gives for it. The innermost dimension is a tight loop.
pub fn for_each_offset<const N: usize>(
    shape: &[usize],
    strides: [&[usize]; N],
    mut f: impl FnMut([usize; N]),
) {
    let rank = shape.len();
    if numel(shape) == 0 {
        return;
    }
    if rank == 0 {
        f([0; N]);
        return;
    }
    let inner = shape[rank - 1];
    let inner_strides: [usize; N] = std::array::from_fn(|k| strides[k][rank - 1]);
    let mut index = vec![0usize; rank - 1];
    let mut base = [0usize; N];
    loop {
        let mut offs = base;
        for _ in 0..inner {
            f(offs);
            for k in 0..N {
                offs[k] += inner_strides[k];
            }
        }
        // Advance the outer multi-index.
        let mut d = rank - 1;
        loop {
            if d == 0 {
                return;
            }
            d -= 1;
            index[d] += 1;
            for k in 0..N {
                base[k] += strides[k][d];
            }
            if index[d] < shape[d] {
                break;
            }
            for k in 0..N {
                base[k] -= strides[k][d] * shape[d];
            }
            index[d] = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn broadcast_follows_numpy() {
        assert_eq!(broadcast_shapes(&[3, 1, 5], &[4, 1]), Some(vec![3, 4, 5]));
        assert_eq!(broadcast_shapes(&[], &[2, 3]), Some(vec![2, 3]));
        assert_eq!(broadcast_shapes(&[2, 3], &[3, 3]), None);
        assert_eq!(broadcast_strides(&[4, 1], &[3, 4, 5]), vec![0, 1, 0]);
        assert!(broadcasts_to(&[1, 5], &[2, 3, 5]));
        assert!(!broadcasts_to(&[2, 5], &[3, 5]));
    }

    #[test]
    fn offsets_walk_row_major() {
        let mut seen = Vec::new();
        for_each_offset(&[2, 3], [&[3, 1], &[0, 1]], |[a, b]| seen.push((a, b)));
        assert_eq!(seen, vec![(0, 0), (1, 1), (2, 2), (3, 0), (4, 1), (5, 2)]);
    }

    #[test]
    #[should_panic(expected = "softmax: axis 2 is out of range for a tensor of rank 2")]
    fn bad_axis_names_op() {
        normalize_axis("softmax", 2, 2);
    }
}
