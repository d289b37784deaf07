//! Finite-difference gradient checks (f64) of every differentiable op of the engine, over
//! proptest-generated shapes (broadcast cases included) and values.
//! `cargo test gradcheck` runs them.

mod gradcheck {
    use autograd::{Tensor, Var};
    use proptest::prelude::*;
    use rankformer_suite::{
        broadcast_pair, gradcheck, shape, tensor_away_from_zero, tensor_distinct, tensor_in,
    };

    /// Two tensors of broadcast-compatible shapes with values in `low..high`.
    fn broadcast_tensors(low: f64, high: f64) -> impl Strategy<Value = (Tensor<f64>, Tensor<f64>)> {
        broadcast_pair()
            .prop_flat_map(move |(a, b)| (tensor_in(a, low, high), tensor_in(b, low, high)))
    }

    /// A tensor and one of its axes.
    fn tensor_and_axis(
        ranks: std::ops::RangeInclusive<usize>,
    ) -> impl Strategy<Value = (Tensor<f64>, usize)> {
        shape(ranks, 4).prop_flat_map(|s| {
            let rank = s.len();
            (tensor_in(s, -2.0, 2.0), 0..rank)
        })
    }

    /// A tensor and a non-empty subset of its axes.
    fn tensor_and_axes(distinct: bool) -> impl Strategy<Value = (Tensor<f64>, Vec<isize>, bool)> {
        shape(1..=4, 4).prop_flat_map(move |s| {
            let rank = s.len();
            let t = if distinct {
                tensor_distinct(s).boxed()
            } else {
                tensor_in(s, -2.0, 2.0).boxed()
            };
            (
                t,
                prop::collection::vec(any::<bool>(), rank),
                0..rank,
                any::<bool>(),
            )
                .prop_map(|(t, pick, forced, keepdim)| {
                    let axes: Vec<isize> = (0..t.rank())
                        .filter(|&i| pick[i] || i == forced)
                        .map(|i| i as isize)
                        .collect();
                    (t, axes, keepdim)
                })
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]

        #[test]
        fn add((a, b) in broadcast_tensors(-2.0, 2.0)) {
            gradcheck(|v| v[0].add(&v[1]), &[a, b])?;
        }

        #[test]
        fn sub((a, b) in broadcast_tensors(-2.0, 2.0)) {
            gradcheck(|v| v[0].sub(&v[1]), &[a, b])?;
        }

        #[test]
        fn mul((a, b) in broadcast_tensors(-2.0, 2.0)) {
            gradcheck(|v| v[0].mul(&v[1]), &[a, b])?;
        }

        #[test]
        fn div((a, b) in broadcast_pair().prop_flat_map(|(a, b)| (tensor_in(a, -2.0, 2.0), tensor_away_from_zero(b, 0.5, 2.0)))) {
            gradcheck(|v| v[0].div(&v[1]), &[a, b])?;
        }

        #[test]
        fn operators((a, b) in broadcast_tensors(0.5, 2.0)) {
            // The divisor b + 7 − 3a stays in [1.5, 7.5] (b − 3a crossed zero, where the
            // gradient explodes and central differences cannot follow: a flaky case).
            gradcheck(|v| &(&(&v[0] + &v[1]) * &v[0]) / &(&v[1].add_scalar(7.0) - &v[0].mul_scalar(3.0)), &[a, b])?;
        }

        #[test]
        fn neg(x in shape(0..=4, 4).prop_flat_map(|s| tensor_in(s, -2.0, 2.0))) {
            gradcheck(|v| v[0].neg(), &[x])?;
        }

        #[test]
        fn scalar_ops(x in shape(0..=4, 4).prop_flat_map(|s| tensor_in(s, -2.0, 2.0)), s in -3.0..3.0f64) {
            gradcheck(|v| v[0].add_scalar(s).mul_scalar(s).sub_scalar(1.5).div_scalar(0.7), &[x])?;
        }

        #[test]
        fn exp(x in shape(1..=4, 4).prop_flat_map(|s| tensor_in(s, -3.0, 3.0))) {
            gradcheck(|v| v[0].exp(), &[x])?;
        }

        #[test]
        fn log(x in shape(1..=4, 4).prop_flat_map(|s| tensor_in(s, 0.2, 5.0))) {
            gradcheck(|v| v[0].log(), &[x])?;
        }

        #[test]
        fn sqrt(x in shape(1..=4, 4).prop_flat_map(|s| tensor_in(s, 0.2, 5.0))) {
            gradcheck(|v| v[0].sqrt(), &[x])?;
        }

        #[test]
        fn powf(x in shape(1..=4, 4).prop_flat_map(|s| tensor_in(s, 0.2, 3.0)), p in -2.5..3.5f64) {
            gradcheck(|v| v[0].powf(p), &[x])?;
        }

        #[test]
        fn abs(x in shape(1..=4, 4).prop_flat_map(|s| tensor_away_from_zero(s, 1e-3, 2.0))) {
            gradcheck(|v| v[0].abs(), &[x])?;
        }

        #[test]
        fn relu(x in shape(1..=4, 4).prop_flat_map(|s| tensor_away_from_zero(s, 1e-3, 2.0))) {
            gradcheck(|v| v[0].relu(), &[x])?;
        }

        #[test]
        fn gelu(x in shape(1..=4, 4).prop_flat_map(|s| tensor_in(s, -4.0, 4.0))) {
            gradcheck(|v| v[0].gelu(), &[x])?;
        }

        #[test]
        fn tanh(x in shape(1..=4, 4).prop_flat_map(|s| tensor_in(s, -3.0, 3.0))) {
            gradcheck(|v| v[0].tanh(), &[x])?;
        }

        #[test]
        fn sigmoid(x in shape(1..=4, 4).prop_flat_map(|s| tensor_in(s, -6.0, 6.0))) {
            gradcheck(|v| v[0].sigmoid(), &[x])?;
        }

        #[test]
        fn square(x in shape(1..=3, 4).prop_flat_map(|s| tensor_in(s, -2.0, 2.0))) {
            gradcheck(|v| v[0].square(), &[x])?;
        }

        #[test]
        fn matmul_2d(
            (a, b, ta, tb) in (1..5usize, 1..5usize, 1..5usize, any::<bool>(), any::<bool>())
                .prop_flat_map(|(m, k, n, ta, tb)| {
                    let sa = if ta { vec![k, m] } else { vec![m, k] };
                    let sb = if tb { vec![n, k] } else { vec![k, n] };
                    (tensor_in(sa, -2.0, 2.0), tensor_in(sb, -2.0, 2.0), Just(ta), Just(tb))
                })
        ) {
            gradcheck(|v| v[0].matmul_t(&v[1], ta, tb), &[a, b])?;
        }

        #[test]
        fn matmul_batched_broadcast(
            (a, b, ta, tb) in (broadcast_pair(), 1..4usize, 1..4usize, 1..4usize, any::<bool>(), any::<bool>())
                .prop_flat_map(|((ba, bb), m, k, n, ta, tb)| {
                    let mut sa = ba.clone();
                    sa.extend(if ta { [k, m] } else { [m, k] });
                    let mut sb = bb.clone();
                    sb.extend(if tb { [n, k] } else { [k, n] });
                    (tensor_in(sa, -2.0, 2.0), tensor_in(sb, -2.0, 2.0), Just(ta), Just(tb))
                })
        ) {
            gradcheck(|v| v[0].matmul_t(&v[1], ta, tb), &[a, b])?;
        }

        #[test]
        fn linear(
            (x, w, b) in (1..6usize, 1..5usize, 1..5usize)
                .prop_flat_map(|(rows, inputs, outputs)| (
                    tensor_in(vec![rows, inputs], -2.0, 2.0),
                    tensor_in(vec![outputs, inputs], -2.0, 2.0),
                    tensor_in(vec![outputs], -2.0, 2.0),
                ))
        ) {
            gradcheck(|v| v[0].linear(&v[1], &v[2]), &[x, w, b])?;
        }

        #[test]
        fn linear_relu(
            (x, w, b) in (1..6usize, 1..5usize, 1..5usize)
                .prop_flat_map(|(rows, inputs, outputs)| (
                    tensor_in(vec![rows, inputs], -2.0, 2.0),
                    tensor_in(vec![outputs, inputs], -2.0, 2.0),
                    tensor_in(vec![outputs], -2.0, 2.0),
                ))
        ) {
            // Finite differences are meaningless across ReLU's kink: every pre-activation
            // must be clear of zero.
            let (n, k) = (w.shape()[0], w.shape()[1]);
            let clear = x.data().chunks(k).all(|row| {
                (0..n).all(|o| {
                    let z: f64 = row.iter().zip(&w.data()[o * k..][..k]).map(|(a, b)| a * b).sum();
                    (z + b.data()[o]).abs() > 1e-3
                })
            });
            prop_assume!(clear);
            gradcheck(|v| v[0].linear_relu(&v[1], &v[2]), &[x, w, b])?;
        }

        #[test]
        fn matmul_matrix_times_batch(
            (a, b) in (1..4usize, 1..4usize, 1..4usize, 1..4usize)
                .prop_flat_map(|(batch, m, k, n)| (tensor_in(vec![m, k], -2.0, 2.0), tensor_in(vec![batch, k, n], -2.0, 2.0)))
        ) {
            gradcheck(|v| v[0].matmul(&v[1]), &[a, b])?;
        }

        #[test]
        fn sum((x, axes, keepdim) in tensor_and_axes(false)) {
            gradcheck(|v| v[0].sum(&axes, keepdim), &[x])?;
        }

        #[test]
        fn sum_all(x in shape(0..=4, 4).prop_flat_map(|s| tensor_in(s, -2.0, 2.0))) {
            gradcheck(|v| v[0].sum_all(), &[x])?;
        }

        #[test]
        fn mean((x, axes, keepdim) in tensor_and_axes(false)) {
            gradcheck(|v| v[0].mean(&axes, keepdim), &[x])?;
        }

        #[test]
        fn max((x, axes, keepdim) in tensor_and_axes(true)) {
            gradcheck(|v| v[0].max(&axes, keepdim), &[x])?;
        }

        #[test]
        fn min((x, axes, keepdim) in tensor_and_axes(true)) {
            gradcheck(|v| v[0].min(&axes, keepdim), &[x])?;
        }

        #[test]
        fn reshape(x in shape(1..=4, 4).prop_flat_map(|s| tensor_in(s, -2.0, 2.0))) {
            let n = x.numel();
            gradcheck(|v| v[0].reshape(&[n, 1]).reshape(&[1, usize::MAX]), &[x])?;
        }

        #[test]
        fn permute((x, perm) in shape(1..=4, 4).prop_flat_map(|s| {
            let rank = s.len();
            (tensor_in(s, -2.0, 2.0), Just((0..rank).collect::<Vec<_>>()).prop_shuffle())
        })) {
            gradcheck(|v| v[0].permute(&perm), &[x])?;
        }

        #[test]
        fn transpose((x, a) in tensor_and_axis(2..=4)) {
            gradcheck(|v| v[0].transpose(a as isize, -1), &[x])?;
        }

        #[test]
        fn narrow(((x, axis), start, len) in (tensor_and_axis(1..=4), 0..4usize, 1..4usize)) {
            let dim = x.shape()[axis];
            let start = start % dim;
            let len = 1 + (len - 1) % (dim - start);
            gradcheck(|v| v[0].narrow(axis as isize, start, len), &[x])?;
        }

        #[test]
        fn concat((parts, axis) in (shape(1..=3, 3), 1..4usize).prop_flat_map(|(s, count)| {
            let rank = s.len();
            (Just(s), Just(count), 0..rank, prop::collection::vec(1..4usize, count))
        }).prop_flat_map(|(s, _, axis, sizes)| {
            let parts: Vec<_> = sizes.iter().map(|&len| {
                let mut ps = s.clone();
                ps[axis] = len;
                tensor_in(ps, -2.0, 2.0)
            }).collect();
            (parts, Just(axis))
        })) {
            gradcheck(|v| Var::concat(&v.iter().collect::<Vec<_>>(), axis as isize), &parts)?;
        }

        #[test]
        fn stack((parts, axis) in (shape(1..=3, 3), 1..4usize).prop_flat_map(|(s, count)| {
            let rank = s.len();
            (prop::collection::vec(tensor_in(s, -2.0, 2.0), count), 0..=rank)
        })) {
            gradcheck(|v| Var::stack(&v.iter().collect::<Vec<_>>(), axis as isize), &parts)?;
        }

        #[test]
        fn broadcast_to((small, full) in broadcast_pair().prop_map(|(a, b)| {
            if a.len() > b.len() || (a.len() == b.len() && a.iter().product::<usize>() >= b.iter().product::<usize>()) { (b, a) } else { (a, b) }
        }).prop_flat_map(|(small, full)| (tensor_in(small, -2.0, 2.0), Just(full)))) {
            prop_assume!(autograd::shape::broadcasts_to(small.shape(), &full));
            gradcheck(|v| v[0].broadcast_to(&full), &[small])?;
        }

        #[test]
        fn index_select(((x, axis), picks) in (tensor_and_axis(1..=4), prop::collection::vec(0..8usize, 1..6))) {
            let dim = x.shape()[axis];
            let indices: Vec<usize> = picks.iter().map(|p| p % dim).collect();
            gradcheck(|v| v[0].index_select(axis as isize, &indices), &[x])?;
        }

        #[test]
        fn gather(((x, axis), raw) in (tensor_and_axis(1..=3), prop::collection::vec(0..16usize, 64))) {
            let mut ishape = x.shape().to_vec();
            ishape[axis] = 1 + raw[0] % 4;
            let dim = x.shape()[axis];
            let index = Tensor::from_fn(&ishape, |i| raw[i % raw.len()] % dim);
            gradcheck(|v| v[0].gather(axis as isize, &index), &[x])?;
        }

        #[test]
        fn where_cond(((a, b), bits) in (broadcast_tensors(-2.0, 2.0), prop::collection::vec(any::<bool>(), 256))) {
            let full = autograd::shape::broadcast_shapes(a.shape(), b.shape()).unwrap();
            let cond = Tensor::from_fn(&full, |i| bits[i % bits.len()]);
            gradcheck(|v| Var::where_cond(&cond, &v[0], &v[1]), &[a, b])?;
        }

        #[test]
        fn masked_fill((x, bits) in (shape(1..=4, 4).prop_flat_map(|s| tensor_in(s, -2.0, 2.0)), prop::collection::vec(any::<bool>(), 256))) {
            let mask = Tensor::from_fn(x.shape(), |i| bits[i % bits.len()]);
            gradcheck(|v| v[0].masked_fill(&mask, -7.0), &[x])?;
        }

        #[test]
        fn softmax((x, axis) in tensor_and_axis(1..=4)) {
            gradcheck(|v| v[0].softmax(axis as isize), &[x])?;
        }

        #[test]
        fn log_softmax((x, axis) in tensor_and_axis(1..=4)) {
            gradcheck(|v| v[0].log_softmax(axis as isize), &[x])?;
        }

        #[test]
        fn softmax_with_masked_entries_and_rows((x, bits) in (shape(2..=3, 5).prop_flat_map(|s| tensor_in(s, -2.0, 2.0)), prop::collection::vec(any::<bool>(), 128))) {
            // Row 0 is masked everywhere; other entries are masked at random.
            let last = *x.shape().last().unwrap();
            let mask = Tensor::from_fn(x.shape(), |i| i < last || bits[i % bits.len()]);
            gradcheck(|v| v[0].masked_fill(&mask, f64::NEG_INFINITY).softmax(-1), std::slice::from_ref(&x))?;
            // log_softmax gives -inf at masked entries: multiply them away before the check.
            let keep = Tensor::from_fn(x.shape(), |i| if mask.data()[i] { 0.0 } else { 1.0 });
            gradcheck(|v| {
                let lp = v[0].masked_fill(&mask, f64::NEG_INFINITY).log_softmax(-1);
                lp.masked_fill(&mask, 0.0).mul(&v[0].constant_like(keep.clone()))
            }, &[x])?;
        }

        #[test]
        fn layer_norm(x in shape(1..=3, 5).prop_flat_map(|s| {
            let d = *s.last().unwrap();
            (tensor_in(s, -2.0, 2.0), tensor_in(vec![d], 0.5, 1.5), tensor_in(vec![d], -0.5, 0.5))
        })) {
            let (x, g, b) = x;
            prop_assume!(x.shape().last() != Some(&1));
            gradcheck(|v| v[0].layer_norm(&v[1], &v[2], 1e-5), &[x, g, b])?;
        }

        #[test]
        fn cumsum((x, axis) in tensor_and_axis(1..=4)) {
            gradcheck(|v| v[0].cumsum(axis as isize), &[x])?;
        }

        #[test]
        fn mse((a, b) in shape(1..=4, 4).prop_flat_map(|s| (tensor_in(s.clone(), -2.0, 2.0), tensor_in(s, -2.0, 2.0)))) {
            gradcheck(|v| v[0].mse(&v[1]), &[a, b])?;
        }

        #[test]
        fn soft_cross_entropy(((z, axis), raw) in (tensor_and_axis(1..=3), prop::collection::vec(0.0..1.0f64, 64))) {
            let target = Tensor::from_fn(z.shape(), |i| raw[i % raw.len()]);
            gradcheck(|v| v[0].soft_cross_entropy(&target, axis as isize), &[z])?;
        }
    }
}
