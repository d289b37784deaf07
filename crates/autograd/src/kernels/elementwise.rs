//! Elementwise maps and NumPy-broadcasting binary operations.

use super::output::filled;
use super::{PARALLEL_CHUNK, PARALLEL_MIN_ELEMENTS};
use crate::element::Float;
use crate::shape::{broadcast_shapes, broadcast_strides, numel, strides};
use crate::tensor::Tensor;

/// Applies `f` to every element, in parallel when the tensor is large.
pub fn map<T: Float>(x: &Tensor<T>, f: impl Fn(T) -> T + Sync) -> Tensor<T> {
    let src = x.data();
    let parallel = src.len() >= PARALLEL_MIN_ELEMENTS;
    let out = filled(src.len(), PARALLEL_CHUNK, parallel, |c, o| {
        let s = &src[c * PARALLEL_CHUNK..][..o.len()];
        o.iter_mut().zip(s).for_each(|(o, &s)| *o = f(s));
    });
    Tensor::from_vec(out, x.shape())
}

/// Combines two same-shape tensors elementwise, in parallel when large.
///
/// # Panics
/// If the shapes differ.
#[track_caller]
pub fn zip_same<T: Float>(
    op: &str,
    a: &Tensor<T>,
    b: &Tensor<T>,
    f: impl Fn(T, T) -> T + Sync,
) -> Tensor<T> {
    assert_eq!(
        a.shape(),
        b.shape(),
        "{op}: shapes {:?} and {:?} must be equal",
        a.shape(),
        b.shape()
    );
    let (x, y) = (a.data(), b.data());
    let parallel = x.len() >= PARALLEL_MIN_ELEMENTS;
    let out = filled(x.len(), PARALLEL_CHUNK, parallel, |c, o| {
        let at = c * PARALLEL_CHUNK;
        let (x, y) = (&x[at..][..o.len()], &y[at..][..o.len()]);
        for ((o, &x), &y) in o.iter_mut().zip(x).zip(y) {
            *o = f(x, y);
        }
    });
    Tensor::from_vec(out, a.shape())
}

/// Combines two tensors elementwise under NumPy broadcasting.
///
/// # Panics
/// If the shapes do not broadcast; the message names `op` and both shapes.
#[track_caller]
pub fn zip_broadcast<T: Float>(
    op: &str,
    a: &Tensor<T>,
    b: &Tensor<T>,
    f: impl Fn(T, T) -> T + Sync,
) -> Tensor<T> {
    if a.shape() == b.shape() {
        return zip_same(op, a, b, f);
    }
    let Some(out_shape) = broadcast_shapes(a.shape(), b.shape()) else {
        panic!(
            "{op}: shapes {:?} and {:?} do not broadcast",
            a.shape(),
            b.shape()
        )
    };
    if b.numel() == 1 {
        let y = b.data()[0];
        return map(a, |x| f(x, y)).reshape(&out_shape);
    }
    if a.numel() == 1 {
        let x = a.data()[0];
        return map(b, |y| f(x, y)).reshape(&out_shape);
    }
    let sa = broadcast_strides(a.shape(), &out_shape);
    let sb = broadcast_strides(b.shape(), &out_shape);
    let len = numel(&out_shape);
    let rank = out_shape.len();
    let inner = out_shape[rank - 1];
    let (xa, xb) = (a.data(), b.data());
    let (ia, ib) = (sa[rank - 1], sb[rank - 1]);
    let out_strides = strides(&out_shape);
    let fill_rows = |first_row: usize, rows: &mut [T]| {
        for (r, row) in rows.chunks_mut(inner).enumerate() {
            let flat = (first_row + r) * inner;
            let (mut oa, mut ob) = (0, 0);
            for d in 0..rank - 1 {
                let i = flat / out_strides[d] % out_shape[d];
                oa += i * sa[d];
                ob += i * sb[d];
            }
            match (ia, ib) {
                (1, 1) => row
                    .iter_mut()
                    .zip(&xa[oa..oa + inner])
                    .zip(&xb[ob..ob + inner])
                    .for_each(|((o, &x), &y)| *o = f(x, y)),
                (1, 0) => {
                    let y = xb[ob];
                    row.iter_mut()
                        .zip(&xa[oa..oa + inner])
                        .for_each(|(o, &x)| *o = f(x, y));
                }
                (0, 1) => {
                    let x = xa[oa];
                    row.iter_mut()
                        .zip(&xb[ob..ob + inner])
                        .for_each(|(o, &y)| *o = f(x, y));
                }
                _ => {
                    for o in row.iter_mut() {
                        *o = f(xa[oa], xb[ob]);
                        oa += ia;
                        ob += ib;
                    }
                }
            }
        }
    };
    let rows_per_chunk = PARALLEL_CHUNK.div_ceil(inner.max(1));
    let parallel = len >= PARALLEL_MIN_ELEMENTS;
    let out = filled(len, rows_per_chunk * inner, parallel, |c, chunk| {
        fill_rows(c * rows_per_chunk, chunk)
    });
    Tensor::from_vec(out, &out_shape)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn broadcast_add_matches_manual() {
        let a = Tensor::<f64>::from_fn(&[2, 1, 3], |i| i as f64);
        let b = Tensor::<f64>::from_fn(&[4, 1], |i| 10.0 * i as f64);
        let c = zip_broadcast("add", &a, &b, |x, y| x + y);
        assert_eq!(c.shape(), &[2, 4, 3]);
        assert_eq!(c.at(&[1, 2, 1]), 4.0 + 20.0);
        assert_eq!(c.at(&[0, 3, 2]), 2.0 + 30.0);
    }

    #[test]
    fn large_broadcast_uses_same_values_as_small_path() {
        let a = Tensor::<f32>::from_fn(&[300, 1, 128], |i| (i % 97) as f32);
        let b = Tensor::<f32>::from_fn(&[3, 128], |i| (i % 13) as f32);
        let c = zip_broadcast("mul", &a, &b, |x, y| x * y);
        assert_eq!(c.shape(), &[300, 3, 128]);
        for (i, j, k) in [(0, 0, 0), (299, 2, 127), (150, 1, 64)] {
            assert_eq!(c.at(&[i, j, k]), a.at(&[i, 0, k]) * b.at(&[j, k]));
        }
    }

    #[test]
    #[should_panic(expected = "div: shapes [2, 3] and [4] do not broadcast")]
    fn incompatible_shapes_name_op() {
        let a = Tensor::<f32>::zeros(&[2, 3]);
        let b = Tensor::<f32>::zeros(&[4]);
        zip_broadcast("div", &a, &b, |x, y| x / y);
    }
}
