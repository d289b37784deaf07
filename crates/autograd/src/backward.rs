//! Every vector-Jacobian product, in one match: given the gradient of a node's output,
//! the gradient of each of its operands.

use crate::element::Float;
use crate::kernels::elementwise::{map, zip_broadcast, zip_same};
use crate::kernels::layer_norm::layer_norm_backward;
use crate::kernels::layout::{
    cumsum, index_add, inverse_permutation, mask_grad, narrow, pad_axis, permute, scatter_add,
};
use crate::kernels::matmul::matmul;
use crate::kernels::reduce::{broadcast_to, sum_to_shape};
use crate::kernels::softmax::{log_softmax_backward, softmax_backward};
use crate::op::Op;
use crate::tensor::Tensor;

/// Gradient of every operand of `op`, given the gradient `g` of its output. Entries are `None`
/// where `needs` is false (that operand is a constant) or the op passes no gradient there.
pub(crate) fn vector_jacobian_products<T: Float>(
    op: &Op<T>,
    g: &Tensor<T>,
    needs: &[bool],
) -> Vec<Option<Tensor<T>>> {
    let want = |i: usize| needs.get(i).copied().unwrap_or(false);
    let half = T::from_f64(0.5);
    match op {
        Op::Leaf => vec![],
        Op::Add { a_shape, b_shape } => vec![
            want(0).then(|| sum_to_shape(g, a_shape)),
            want(1).then(|| sum_to_shape(g, b_shape)),
        ],
        Op::Sub { a_shape, b_shape } => vec![
            want(0).then(|| sum_to_shape(g, a_shape)),
            want(1).then(|| sum_to_shape(&map(g, |v| -v), b_shape)),
        ],
        Op::Mul { a, b } => vec![
            want(0).then(|| sum_to_shape(&zip_broadcast("mul", g, b, |g, b| g * b), a.shape())),
            want(1).then(|| sum_to_shape(&zip_broadcast("mul", g, a, |g, a| g * a), b.shape())),
        ],
        Op::Div { a, b } => vec![
            want(0).then(|| sum_to_shape(&zip_broadcast("div", g, b, |g, b| g / b), a.shape())),
            want(1).then(|| {
                let ga = zip_broadcast("div", g, a, |g, a| g * a);
                let full = zip_broadcast("div", &ga, b, |ga, b| -ga / (b * b));
                sum_to_shape(&full, b.shape())
            }),
        ],
        Op::Neg => vec![Some(map(g, |v| -v))],
        Op::AddScalar => vec![Some(g.clone())],
        Op::MulScalar(s) => {
            let s = *s;
            vec![Some(map(g, |v| v * s))]
        }
        Op::Exp { out } => vec![Some(zip_same("exp", g, out, |g, y| g * y))],
        Op::Log { x } => vec![Some(zip_same("log", g, x, |g, x| g / x))],
        Op::Sqrt { out } => vec![Some(zip_same("sqrt", g, out, |g, y| g * half / y))],
        Op::Powf { x, p } => {
            let p = *p;
            vec![Some(zip_same("powf", g, x, |g, x| {
                g * p * x.powf(p - T::ONE)
            }))]
        }
        Op::Abs { x } => vec![Some(zip_same("abs", g, x, |g, x| {
            if x > T::ZERO {
                g
            } else if x < T::ZERO {
                -g
            } else {
                T::ZERO
            }
        }))],
        Op::Relu { x } => vec![Some(zip_same("relu", g, x, |g, x| {
            if x > T::ZERO { g } else { T::ZERO }
        }))],
        Op::Gelu { x } => {
            let inv_sqrt2 = T::from_f64(std::f64::consts::FRAC_1_SQRT_2);
            let inv_sqrt_2pi = T::from_f64(
                0.5 * std::f64::consts::FRAC_2_SQRT_PI * std::f64::consts::FRAC_1_SQRT_2,
            );
            vec![Some(zip_same("gelu", g, x, |g, x| {
                let cdf = half * (T::ONE + (x * inv_sqrt2).erf());
                let pdf = inv_sqrt_2pi * (-half * x * x).exp();
                g * (cdf + x * pdf)
            }))]
        }
        Op::Tanh { out } => vec![Some(zip_same("tanh", g, out, |g, y| g * (T::ONE - y * y)))],
        Op::Sigmoid { out } => vec![Some(zip_same("sigmoid", g, out, |g, y| {
            g * y * (T::ONE - y)
        }))],
        Op::Linear { x, w, relu_out } => {
            // y = act(z), z = x Wᵀ + b: dz = g (or g where y > 0 for ReLU, i.e. z > 0),
            // dx = dz W, dW = dzᵀ x, db = Σ_rows dz.
            let masked = relu_out.as_ref().map(|y| {
                zip_same(
                    "linear_relu",
                    g,
                    y,
                    |g, y| if y > T::ZERO { g } else { T::ZERO },
                )
            });
            let g = masked.as_ref().unwrap_or(g);
            vec![
                want(0).then(|| matmul(g, w, false, false)),
                want(1).then(|| matmul(g, x, true, false)),
                want(2).then(|| sum_to_shape(g, &[w.shape()[0]])),
            ]
        }
        Op::MatMul { a, b, ta, tb } => {
            let (ta, tb) = (*ta, *tb);
            let da = want(0).then(|| {
                let full = match (ta, tb) {
                    (false, false) => matmul(g, b, false, true),
                    (false, true) => matmul(g, b, false, false),
                    (true, false) => matmul(b, g, false, true),
                    (true, true) => matmul(b, g, true, true),
                };
                sum_to_shape(&full, a.shape())
            });
            let db = want(1).then(|| {
                let full = match (ta, tb) {
                    (false, false) => matmul(a, g, true, false),
                    (false, true) => matmul(g, a, true, false),
                    (true, false) => matmul(a, g, false, false),
                    (true, true) => matmul(g, a, true, true),
                };
                sum_to_shape(&full, b.shape())
            });
            vec![da, db]
        }
        Op::Sum {
            in_shape,
            keep_shape,
        } => {
            vec![Some(broadcast_to(&g.reshape(keep_shape), in_shape))]
        }
        Op::Mean {
            in_shape,
            keep_shape,
            count,
        } => {
            let scale = T::ONE / T::from_usize(*count);
            vec![Some(map(
                &broadcast_to(&g.reshape(keep_shape), in_shape),
                |v| v * scale,
            ))]
        }
        Op::Extremum { in_shape, arg } => {
            let mut out = Tensor::zeros(in_shape);
            let dst = out.data_mut();
            for (&i, &v) in arg.iter().zip(g.data()) {
                dst[i] += v;
            }
            vec![Some(out)]
        }
        Op::Reshape { in_shape } => vec![Some(g.reshape(in_shape))],
        Op::Permute { perm } => vec![Some(permute(g, &inverse_permutation(perm)))],
        Op::Narrow { axis, start, full } => vec![Some(pad_axis(g, *axis, *start, *full))],
        Op::Concat { axis, sizes } => {
            let mut start = 0;
            sizes
                .iter()
                .enumerate()
                .map(|(i, &len)| {
                    let part = want(i).then(|| narrow(g, *axis, start, len));
                    start += len;
                    part
                })
                .collect()
        }
        Op::BroadcastTo { in_shape } => vec![Some(sum_to_shape(g, in_shape))],
        Op::IndexSelect { axis, indices, len } => vec![Some(index_add(g, *axis, indices, *len))],
        Op::Gather {
            axis,
            index,
            in_shape,
        } => vec![Some(scatter_add(g, *axis, index, in_shape))],
        Op::Where {
            cond,
            a_shape,
            b_shape,
        } => vec![
            want(0).then(|| sum_to_shape(&mask_grad(cond, g, true), a_shape)),
            want(1).then(|| sum_to_shape(&mask_grad(cond, g, false), b_shape)),
        ],
        Op::Softmax { axis, out } => vec![Some(softmax_backward(out, g, *axis))],
        Op::LogSoftmax { axis, x, out } => vec![Some(log_softmax_backward(x, out, g, *axis))],
        Op::LayerNorm { saved, gamma } => {
            let (dx, dgamma, dbeta) = layer_norm_backward(saved, gamma, g);
            vec![
                Some(dx),
                want(1).then_some(dgamma),
                want(2).then_some(dbeta),
            ]
        }
        Op::Cumsum { axis } => vec![Some(cumsum(g, *axis, true))],
        Op::Mse { diff } => {
            let scale = g.item() * T::from_f64(2.0) / T::from_usize(diff.numel().max(1));
            let da = map(diff, |d| d * scale);
            let db = want(1).then(|| map(&da, |v| -v));
            vec![Some(da), db]
        }
        Op::SoftCrossEntropy {
            probs,
            target,
            axis,
            rows,
        } => {
            let scale = g.item() / T::from_usize((*rows).max(1));
            let mass = sum_to_shape(
                target,
                &crate::kernels::reduce::keepdim_shape(target.shape(), &[*axis]),
            );
            let pm = zip_broadcast("soft_cross_entropy", probs, &mass, |p, m| p * m);
            vec![Some(zip_same(
                "soft_cross_entropy",
                &pm,
                target,
                |pm, q| (pm - q) * scale,
            ))]
        }
        Op::Custom(custom) => {
            let grads = custom.backward(g, needs);
            assert_eq!(
                grads.len(),
                needs.len(),
                "{}: backward returned {} gradients for {} operands",
                custom.name(),
                grads.len(),
                needs.len()
            );
            grads
        }
    }
}
