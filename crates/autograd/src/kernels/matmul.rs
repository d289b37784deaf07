//! Matrix products over faer: 2-D and batched, broadcast batch dimensions, either operand
//! transposed without a copy.

use faer::linalg::matmul::matmul as faer_matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::PARALLEL_CHUNK;
use super::output::{filled, filled_from};
use crate::element::Float;
use crate::shape::{broadcast_shapes, broadcast_strides, numel, strides};
use crate::tensor::Tensor;

/// Multiply-adds below which a batch of products is not worth splitting across threads.
const PARALLEL_MIN_MACS: usize = 1 << 15;

/// The shapes of one matmul: batch shape and `m × k @ k × n`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MatmulDims {
    /// Broadcast batch shape of the output.
    pub batch: Vec<usize>,
    /// Rows of the (possibly transposed) left operand.
    pub m: usize,
    /// Inner dimension.
    pub k: usize,
    /// Columns of the (possibly transposed) right operand.
    pub n: usize,
}

/// Checks operand shapes and returns the product's dimensions.
///
/// # Panics
/// If either operand has rank below 2, the inner dimensions differ or the batch dimensions
/// do not broadcast; the message names both shapes.
#[track_caller]
pub fn matmul_dims(a: &[usize], b: &[usize], ta: bool, tb: bool) -> MatmulDims {
    assert!(
        a.len() >= 2 && b.len() >= 2,
        "matmul: operands need rank >= 2, got {a:?} and {b:?}"
    );
    let (ra, ca) = (a[a.len() - 2], a[a.len() - 1]);
    let (rb, cb) = (b[b.len() - 2], b[b.len() - 1]);
    let (m, ka) = if ta { (ca, ra) } else { (ra, ca) };
    let (kb, n) = if tb { (cb, rb) } else { (rb, cb) };
    assert_eq!(
        ka,
        kb,
        "matmul: inner dimensions differ for {a:?}{} @ {b:?}{}",
        if ta { "ᵀ" } else { "" },
        if tb { "ᵀ" } else { "" }
    );
    let Some(batch) = broadcast_shapes(&a[..a.len() - 2], &b[..b.len() - 2]) else {
        panic!("matmul: batch dimensions of {a:?} and {b:?} do not broadcast")
    };
    MatmulDims { batch, m, k: ka, n }
}

/// A zero-copy view of one stored matrix, transposed when asked.
#[inline]
fn view<T: Float>(data: &[T], rows: usize, cols: usize, transpose: bool) -> MatRef<'_, T> {
    let mat = MatRef::from_row_major_slice(data, rows, cols);
    if transpose { mat.transpose() } else { mat }
}

/// `op(a) @ op(b)` where `op` transposes the last two dimensions when its flag is set.
/// Batch dimensions broadcast under NumPy rules.
///
/// Work is spread over rayon threads across the batch when there are enough products to
/// share; a single large product is split inside faer instead.
///
/// # Panics
/// See [`matmul_dims`].
#[track_caller]
pub fn matmul<T: Float>(a: &Tensor<T>, b: &Tensor<T>, ta: bool, tb: bool) -> Tensor<T> {
    let dims = matmul_dims(a.shape(), b.shape(), ta, tb);
    let MatmulDims { ref batch, m, k, n } = dims;
    let (sa, sb) = (a.shape(), b.shape());
    let (ra, ca) = (sa[sa.len() - 2], sa[sa.len() - 1]);
    let (rb, cb) = (sb[sb.len() - 2], sb[sb.len() - 1]);
    let batches = numel(batch);
    let mut out_shape = batch.clone();
    out_shape.extend([m, n]);
    if batches * m * n == 0 {
        return Tensor::zeros(&out_shape);
    }
    let a_batch = broadcast_strides(&sa[..sa.len() - 2], batch);
    let b_batch = broadcast_strides(&sb[..sb.len() - 2], batch);
    let batch_strides = strides(batch);
    let offset = |bi: usize, own: &[usize], mat: usize| -> usize {
        let mut off = 0;
        for d in 0..batch.len() {
            off += (bi / batch_strides[d] % batch[d]) * own[d];
        }
        off * mat
    };
    let (xa, xb) = (a.data(), b.data());
    let product = |bi: usize, dst: &mut [T], par: Par| {
        let oa = offset(bi, &a_batch, ra * ca);
        let ob = offset(bi, &b_batch, rb * cb);
        let lhs = view(&xa[oa..oa + ra * ca], ra, ca, ta);
        let rhs = view(&xb[ob..ob + rb * cb], rb, cb, tb);
        let dst = MatMut::from_row_major_slice_mut(dst, m, n);
        faer_matmul(dst, Accum::Replace, lhs, rhs, T::ONE, par);
    };
    let threads = rayon::current_num_threads();
    let macs = batches * m * n * k;
    // Output chunks are zeroed by the threads that write them (`filled`), not up front.
    let out = if batches >= 2 * threads && macs >= PARALLEL_MIN_MACS && threads > 1 {
        filled(batches * m * n, m * n, true, |bi, dst| {
            product(bi, dst, Par::Seq)
        })
    } else {
        let par = if threads > 1 && m * n * k >= PARALLEL_MIN_MACS {
            Par::rayon(threads)
        } else {
            Par::Seq
        };
        // Zeroed in parallel row blocks when the products themselves run in parallel.
        let mut out = filled(batches * m * n, PARALLEL_CHUNK, par != Par::Seq, |_, _| {});
        for (bi, dst) in out.chunks_mut(m * n).enumerate() {
            product(bi, dst, par);
        }
        out
    };
    Tensor::from_vec(out, &out_shape)
}

/// Rows of a [`linear`] output computed together (one sequential GEMM per block).
const LINEAR_BLOCK_ROWS: usize = 128;

/// `x Wᵀ + b` for `x` `[rows, in]`, `W` `[out, in]`, `b` `[out]`: each block of
/// [`LINEAR_BLOCK_ROWS`] output rows is initialised with the bias and then accumulated into
/// by one GEMM, on the thread that owns the block — no zeroed buffer and no separate pass
/// adding the bias. With `relu`, the block is rectified while still in cache (`max(·, 0)`).
/// Blocks are fixed by the shape, so results do not depend on the thread count.
///
/// # Panics
/// If the shapes do not fit; the message names them.
#[track_caller]
pub fn linear<T: Float>(x: &Tensor<T>, w: &Tensor<T>, b: &Tensor<T>, relu: bool) -> Tensor<T> {
    let (xs, ws, bs) = (x.shape(), w.shape(), b.shape());
    assert!(
        xs.len() == 2 && ws.len() == 2 && xs[1] == ws[1] && bs == [ws[0]],
        "linear: x {xs:?} must be [rows, in], W {ws:?} [out, in] and b {bs:?} [out]"
    );
    let (rows, inputs, outputs) = (xs[0], xs[1], ws[0]);
    if rows * outputs == 0 {
        return Tensor::zeros(&[rows, outputs]);
    }
    let xd = x.data();
    let wt = view(w.data(), outputs, inputs, true);
    let macs = rows * inputs * outputs;
    let parallel = rayon::current_num_threads() > 1 && macs >= PARALLEL_MIN_MACS;
    let block = LINEAR_BLOCK_ROWS * outputs;
    let out = filled_from(b.data(), rows * outputs, block, parallel, |blk, dst| {
        let (r0, n) = (blk * LINEAR_BLOCK_ROWS, dst.len() / outputs);
        let lhs = view(&xd[r0 * inputs..(r0 + n) * inputs], n, inputs, false);
        faer_matmul(
            MatMut::from_row_major_slice_mut(&mut *dst, n, outputs),
            Accum::Add,
            lhs,
            wt,
            T::ONE,
            Par::Seq,
        );
        if relu {
            dst.iter_mut().for_each(|v| *v = v.max(T::ZERO));
        }
    });
    Tensor::from_vec(out, &[rows, outputs])
}

/// `relu(x·W1ᵀ + b1)·W2ᵀ + b2`, a two-layer perceptron, without its hidden rows in memory:
/// each block of [`LINEAR_BLOCK_ROWS`] rows makes its hidden block in a buffer of its own
/// (it stays in the core's cache) and then its output block. The blocks and the products on
/// them are those of [`linear`] twice, so the bits are those of
/// `linear(&linear(x, w1, b1, true), w2, b2, false)`. For inference: nothing is kept for a
/// backward pass.
///
/// # Panics
/// If the shapes do not chain: `x [rows, in]`, `W1 [hidden, in]`, `b1 [hidden]`,
/// `W2 [out, hidden]`, `b2 [out]`.
#[track_caller]
pub fn linear_relu_linear<T: Float>(
    x: &Tensor<T>,
    (w1, b1): (&Tensor<T>, &Tensor<T>),
    (w2, b2): (&Tensor<T>, &Tensor<T>),
) -> Tensor<T> {
    let (xs, w1s, b1s, w2s, b2s) = (x.shape(), w1.shape(), b1.shape(), w2.shape(), b2.shape());
    assert!(
        xs.len() == 2
            && w1s.len() == 2
            && w2s.len() == 2
            && xs[1] == w1s[1]
            && b1s == [w1s[0]]
            && w2s[1] == w1s[0]
            && b2s == [w2s[0]],
        "linear_relu_linear: x {xs:?} must be [rows, in], W1 {w1s:?} [hidden, in], b1 {b1s:?} \
         [hidden], W2 {w2s:?} [out, hidden] and b2 {b2s:?} [out]"
    );
    let (rows, inputs, hidden, outputs) = (xs[0], xs[1], w1s[0], w2s[0]);
    if rows * outputs == 0 {
        return Tensor::zeros(&[rows, outputs]);
    }
    let (xd, b1d) = (x.data(), b1.data());
    let (w1t, w2t) = (
        view(w1.data(), hidden, inputs, true),
        view(w2.data(), outputs, hidden, true),
    );
    let macs = rows * hidden * (inputs + outputs);
    let parallel = rayon::current_num_threads() > 1 && macs >= PARALLEL_MIN_MACS;
    let out = filled_from(
        b2.data(),
        rows * outputs,
        LINEAR_BLOCK_ROWS * outputs,
        parallel,
        |blk, dst| {
            let (r0, n) = (blk * LINEAR_BLOCK_ROWS, dst.len() / outputs);
            let mut h: Vec<T> = b1d.repeat(n);
            let lhs = view(&xd[r0 * inputs..(r0 + n) * inputs], n, inputs, false);
            faer_matmul(
                MatMut::from_row_major_slice_mut(&mut h, n, hidden),
                Accum::Add,
                lhs,
                w1t,
                T::ONE,
                Par::Seq,
            );
            h.iter_mut().for_each(|v| *v = v.max(T::ZERO));
            faer_matmul(
                MatMut::from_row_major_slice_mut(&mut *dst, n, outputs),
                Accum::Add,
                view(&h, n, hidden, false),
                w2t,
                T::ONE,
                Par::Seq,
            );
        },
    );
    Tensor::from_vec(out, &[rows, outputs])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &Tensor<f64>, b: &Tensor<f64>) -> Tensor<f64> {
        let (m, k, n) = (a.shape()[0], a.shape()[1], b.shape()[1]);
        Tensor::from_fn(&[m, n], |f| {
            let (i, j) = (f / n, f % n);
            (0..k).map(|p| a.at(&[i, p]) * b.at(&[p, j])).sum()
        })
    }

    fn transpose(x: &Tensor<f64>) -> Tensor<f64> {
        let (r, c) = (x.shape()[0], x.shape()[1]);
        Tensor::from_fn(&[c, r], |f| x.at(&[f % r, f / r]))
    }

    #[test]
    fn linear_is_x_w_transposed_plus_bias() {
        for rows in [1, 5, 300, 1100] {
            let x = Tensor::<f64>::from_fn(&[rows, 7], |i| (i % 13) as f64 - 6.0);
            let w = Tensor::from_fn(&[4, 7], |i| (i % 5) as f64 * 0.5 - 1.0);
            let b = Tensor::from_fn(&[4], |i| i as f64);
            let got = linear(&x, &w, &b, false);
            let rectified = linear(&x, &w, &b, true);
            let want = naive(&x, &transpose(&w));
            for r in 0..rows {
                for c in 0..4 {
                    assert!((got.at(&[r, c]) - want.at(&[r, c]) - c as f64).abs() < 1e-12);
                    assert_eq!(rectified.at(&[r, c]), got.at(&[r, c]).max(0.0));
                }
            }
        }
    }

    proptest::proptest! {
        /// The fused perceptron gives the bits of its two layers one after the other, for
        /// row counts across the block boundaries, on one thread and on two.
        #[test]
        fn the_fused_perceptron_is_its_two_layers(
            rows in 0usize..400,
            inputs in 1usize..12,
            hidden in 1usize..40,
            outputs in 1usize..9,
            seed in 0u64..1000,
        ) {
            let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
            let mut draw = |shape: &[usize]| Tensor::<f32>::randn(shape, 1.0, &mut rng);
            let (x, w1, b1, w2, b2) = (
                draw(&[rows, inputs]),
                draw(&[hidden, inputs]),
                draw(&[hidden]),
                draw(&[outputs, hidden]),
                draw(&[outputs]),
            );
            let want = linear(&linear(&x, &w1, &b1, true), &w2, &b2, false);
            let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
            for got in [
                linear_relu_linear(&x, (&w1, &b1), (&w2, &b2)),
                pool.install(|| linear_relu_linear(&x, (&w1, &b1), (&w2, &b2))),
            ] {
                proptest::prop_assert_eq!(got.shape(), want.shape());
                let bits = |t: &Tensor<f32>| t.data().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                proptest::prop_assert_eq!(bits(&got), bits(&want));
            }
        }
    }

    #[test]
    fn all_transpose_flags_match_naive() {
        let a = Tensor::<f64>::from_fn(&[3, 4], |i| (i as f64).sin());
        let b = Tensor::<f64>::from_fn(&[4, 5], |i| (i as f64).cos());
        let want = naive(&a, &b);
        let (at, bt) = (transpose(&a), transpose(&b));
        assert!(matmul(&a, &b, false, false).max_abs_diff(&want) < 1e-12);
        assert!(matmul(&at, &b, true, false).max_abs_diff(&want) < 1e-12);
        assert!(matmul(&a, &bt, false, true).max_abs_diff(&want) < 1e-12);
        assert!(matmul(&at, &bt, true, true).max_abs_diff(&want) < 1e-12);
    }

    #[test]
    fn batch_dims_broadcast() {
        let a = Tensor::<f64>::from_fn(&[2, 1, 3, 4], |i| i as f64 * 0.1);
        let b = Tensor::<f64>::from_fn(&[5, 4, 2], |i| i as f64 * 0.01);
        let c = matmul(&a, &b, false, false);
        assert_eq!(c.shape(), &[2, 5, 3, 2]);
        let a1 = Tensor::from_fn(&[3, 4], |f| a.data()[12 + f]);
        let b3 = Tensor::from_fn(&[4, 2], |f| b.data()[3 * 8 + f]);
        let want = naive(&a1, &b3);
        for i in 0..3 {
            for j in 0..2 {
                assert!((c.at(&[1, 3, i, j]) - want.at(&[i, j])).abs() < 1e-12);
            }
        }
    }

    #[test]
    #[should_panic(expected = "matmul: inner dimensions differ for [2, 3] @ [4, 5]")]
    fn inner_mismatch_names_shapes() {
        matmul(
            &Tensor::<f32>::zeros(&[2, 3]),
            &Tensor::zeros(&[4, 5]),
            false,
            false,
        );
    }
}
