//! Gradient checks of composite functions, and proof that the checker catches a wrong rule.

mod gradcheck {
    use autograd::gradcheck::{GradCheckConfig, GradCheckError, check_gradients};
    use autograd::{CustomOp, Tensor, Var};
    use proptest::prelude::*;
    use rankformer_suite::{gradcheck, tensor_in};

    /// A 2-layer MLP with layer norm and GELU: `LN(x W1 + b1) → gelu → W2 + b2`.
    fn mlp(v: &[Var<f64>]) -> Var<f64> {
        let (x, w1, b1, g, beta, w2, b2) = (&v[0], &v[1], &v[2], &v[3], &v[4], &v[5], &v[6]);
        x.matmul(w1)
            .add(b1)
            .layer_norm(g, beta, 1e-5)
            .gelu()
            .matmul(w2)
            .add(b2)
    }

    /// Scaled dot-product attention written from primitives, with an additive per-head bias
    /// and a key-padding mask: `softmax(Q Kᵀ/√d + B, masked) V`.
    fn attention(v: &[Var<f64>], mask: &Tensor<bool>) -> Var<f64> {
        let (q, k, val, bias) = (&v[0], &v[1], &v[2], &v[3]);
        let d = *q.shape().last().unwrap() as f64;
        let scores = q
            .matmul_t(k, false, true)
            .mul_scalar(1.0 / d.sqrt())
            .add(bias);
        scores
            .masked_fill(mask, f64::NEG_INFINITY)
            .softmax(-1)
            .matmul(val)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(16))]

        #[test]
        fn two_layer_mlp_with_layer_norm(
            inputs in (1..5usize, 2..5usize, 2..6usize, 1..4usize).prop_flat_map(|(n, i, h, o)| (
                tensor_in(vec![n, i], -2.0, 2.0),
                tensor_in(vec![i, h], -1.0, 1.0),
                tensor_in(vec![h], -0.5, 0.5),
                tensor_in(vec![h], 0.5, 1.5),
                tensor_in(vec![h], -0.5, 0.5),
                tensor_in(vec![h, o], -1.0, 1.0),
                tensor_in(vec![o], -0.5, 0.5),
            ))
        ) {
            let (x, w1, b1, g, beta, w2, b2) = inputs;
            gradcheck(mlp, &[x, w1, b1, g, beta, w2, b2])?;
        }

        #[test]
        fn softmax_attention_from_primitives(
            (q, k, val, bias, bits) in (1..3usize, 1..3usize, 1..4usize, 1..5usize, 1..4usize).prop_flat_map(|(b, h, lq, lk, d)| (
                tensor_in(vec![b, h, lq, d], -1.5, 1.5),
                tensor_in(vec![b, h, lk, d], -1.5, 1.5),
                tensor_in(vec![b, h, lk, d], -1.5, 1.5),
                tensor_in(vec![1, h, lq, lk], -1.0, 1.0),
                prop::collection::vec(any::<bool>(), b * lk),
            ))
        ) {
            // Key padding: [b, 1, 1, lk], true = masked; some rows end up fully masked.
            let (b, lk) = (q.shape()[0], k.shape()[2]);
            let mask = Tensor::from_vec(bits, &[b, 1, 1, lk]);
            gradcheck(|v| attention(v, &mask), &[q, k, val, bias])?;
        }
    }

    /// `x²` with a deliberately wrong backward rule (`x` instead of `2x`).
    struct WrongSquare {
        x: Tensor<f64>,
    }

    impl CustomOp<f64> for WrongSquare {
        fn name(&self) -> &str {
            "wrong_square"
        }
        fn backward(&self, g: &Tensor<f64>, _needs: &[bool]) -> Vec<Option<Tensor<f64>>> {
            let grad = Tensor::from_fn(g.shape(), |i| g.data()[i] * self.x.data()[i]);
            vec![Some(grad)]
        }
    }

    fn wrong_square(x: &Var<f64>) -> Var<f64> {
        let value = Tensor::from_fn(x.shape(), |i| x.value().data()[i].powi(2));
        Var::custom(
            &[x],
            value,
            WrongSquare {
                x: x.value().clone(),
            },
        )
    }

    #[test]
    fn checker_reports_a_wrong_backward_rule() {
        let x = Tensor::from_vec(vec![0.5, -1.0, 2.0], &[3]);
        let err = check_gradients(|v| wrong_square(&v[0]), &[x], &GradCheckConfig::default())
            .expect_err("a wrong rule must fail the check");
        let GradCheckError::Mismatch {
            worst,
            failed,
            checked,
        } = &err
        else {
            panic!("expected a mismatch, got {err}");
        };
        assert_eq!((*failed, *checked), (3, 3));
        // The worst element is x = 2.0: analytic w·2 against numeric w·4.
        assert_eq!(worst.index, vec![2]);
        assert!(
            (worst.numeric / worst.analytic - 2.0).abs() < 1e-6,
            "{worst}"
        );
        assert!(err.to_string().contains("input 0 at [2]"), "{err}");
    }

    #[test]
    fn checker_passes_the_same_op_with_the_right_rule() {
        let x = Tensor::from_vec(vec![0.5, -1.0, 2.0], &[3]);
        let report = check_gradients(|v| v[0].square(), &[x], &GradCheckConfig::default()).unwrap();
        assert_eq!(report.checked, 3);
        assert!(report.worst.unwrap().score < 1.0);
    }
}
