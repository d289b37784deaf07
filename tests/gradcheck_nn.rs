//! f64 finite-difference checks of every nn layer (linear, grouped linear, layer norm, MLP,
//! dropout), the fused and composed attention (bias, mask, cross-attention cases), multi-head
//! attention, the pre-LN block and a 2-block stack, plus the fused kernel's agreement with the
//! composed reference in f32.

mod gradcheck {
    use autograd::{Tape, Tensor, Var};
    use nn::attention::{composed, fused};
    use nn::{
        Activation, AttentionArgs, AttentionBlock, AttentionKernel, Binding, BlockArgs,
        BlockConfig, GroupedLinear, Init, LayerNorm, Linear, Mlp, Mode, MultiHeadAttention,
        ParamStore, dropout,
    };
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rankformer_suite::{gradcheck, gradcheck_with, tensor_in};

    fn rng(seed: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(seed)
    }

    /// Checks `forward` with respect to the input `x` and every parameter of `store`.
    fn check_layer(
        store: &ParamStore<f64>,
        x: Tensor<f64>,
        mode: Mode,
        forward: impl Fn(&Binding<f64>, &Var<f64>) -> Var<f64>,
    ) -> Result<(), TestCaseError> {
        let mut inputs = vec![x];
        inputs.extend(store.values());
        gradcheck(
            |v| {
                let binding = Binding::from_vars(v[0].tape(), v[1..].to_vec(), mode);
                forward(&binding, &v[0])
            },
            &inputs,
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(12))]

        #[test]
        fn linear(x in (1..4usize, 1..4usize, 1..5usize).prop_flat_map(|(a, b, i)| tensor_in(vec![a, b, i], -2.0, 2.0)), out in 1..5usize, seed in 0..1000u64) {
            let mut store = ParamStore::new();
            let inputs = *x.shape().last().unwrap();
            let layer = Linear::new(&mut store, "lin", inputs, out, true, Init::TorchDefault, &mut rng(seed));
            // Non-zero biases so their gradient path is exercised with real values.
            let b = store.id("lin.bias").unwrap();
            *store.get_mut(b) = Tensor::from_fn(&[out], |i| 0.1 * i as f64 - 0.2);
            check_layer(&store, x, Mode::Eval, |p, x| layer.forward(p, x))?;
        }

        #[test]
        fn grouped_linear(x in (1..4usize, 1..4usize, 1..4usize, 1..5usize).prop_flat_map(|(a, b, g, i)| tensor_in(vec![a, b, g, i], -2.0, 2.0)), out in 1..5usize, seed in 0..1000u64) {
            let mut store = ParamStore::new();
            let (groups, inputs) = (x.shape()[2], x.shape()[3]);
            let layer = GroupedLinear::new(&mut store, "g", groups, inputs, out, Init::TorchDefault, &mut rng(seed));
            let b = store.id("g.bias").unwrap();
            *store.get_mut(b) = Tensor::from_fn(&[groups, out], |i| 0.1 * i as f64 - 0.2);
            check_layer(&store, x, Mode::Eval, |p, x| layer.forward(p, x))?;
        }

        #[test]
        fn layer_norm_layer(x in (1..4usize, 2..6usize).prop_flat_map(|(r, d)| tensor_in(vec![r, d], -2.0, 2.0))) {
            let mut store = ParamStore::new();
            let d = x.shape()[1];
            let ln = LayerNorm::new(&mut store, "ln", d);
            check_layer(&store, x, Mode::Eval, |p, x| ln.forward(p, x))?;
        }

        #[test]
        fn mlp(x in (1..4usize, 1..5usize).prop_flat_map(|(r, i)| tensor_in(vec![r, i], -2.0, 2.0)), act in prop_oneof![Just(Activation::Gelu), Just(Activation::Tanh), Just(Activation::Relu)], seed in 0..1000u64) {
            let mut store = ParamStore::new();
            let i = x.shape()[1];
            let mlp = Mlp::new(&mut store, "mlp", &[i, 6, 5, 2], act, &mut rng(seed));
            // Non-zero biases keep ReLU's pre-activations off its kink even at x = 0 (a random
            // point lands on the kink with probability 0; a shrunk one would not).
            let biases: Vec<_> = store.iter().filter(|p| p.name.ends_with(".bias")).map(|p| p.name.clone()).collect();
            for (k, name) in biases.iter().enumerate() {
                let id = store.id(name).unwrap();
                let n = store.get(id).numel();
                *store.get_mut(id) = Tensor::from_fn(&[n], |j| 0.37 + 0.11 * ((j + k) % 5) as f64);
            }
            check_layer(&store, x, Mode::Eval, |p, x| mlp.forward(p, x))?;
        }

        #[test]
        fn dropout_in_training(x in (1..4usize, 1..6usize).prop_flat_map(|(r, c)| tensor_in(vec![r, c], -2.0, 2.0)), seed in 0..1000u64) {
            // The binding reseeds the mask generator on every pass, so the mask is fixed.
            let store = ParamStore::new();
            check_layer(&store, x, Mode::Train { seed }, |p, x| dropout(p, x, 0.3))?;
        }
    }

    /// Random `[q, kv, bias]` in the layout the kernels take (`q` `[b, lq, h·dh]`, `kv`
    /// `[b, lk, 2·h·dh]`), a bias of the given broadcast shape, a mask, and the head count.
    fn attention_case() -> impl Strategy<Value = (Vec<Tensor<f64>>, Tensor<bool>, usize)> {
        (
            1..3usize,
            1..3usize,
            1..4usize,
            1..5usize,
            1..5usize,
            0..4usize,
        )
            .prop_flat_map(|(b, h, lq, lk, dh, bias_kind)| {
                let bias_shape = match bias_kind {
                    0 => vec![b, h, lq, lk],
                    1 => vec![1, h, lq, lk],
                    2 => vec![b, 1, lq, lk],
                    _ => vec![lq, lk],
                };
                (
                    tensor_in(vec![b, h, lq, dh], -1.5, 1.5),
                    tensor_in(vec![b, h, lk, dh], -1.5, 1.5),
                    tensor_in(vec![b, h, lk, dh], -1.5, 1.5),
                    tensor_in(bias_shape, -1.0, 1.0),
                    prop::collection::vec(prop::bool::weighted(0.3), b * lq * lk),
                    Just((b, h, lq, lk)),
                    any::<bool>(),
                )
                    .prop_map(|(q, k, v, bias, bits, (b, h, lq, lk), row_mask)| {
                        // Either a per-query mask or key padding broadcast over queries.
                        let mask = if row_mask {
                            Tensor::from_vec(bits, &[b, 1, lq, lk])
                        } else {
                            Tensor::from_vec(bits[..b * lk].to_vec(), &[b, 1, 1, lk])
                        };
                        (packed_inputs(&[q, k, v, bias]), mask, h)
                    })
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        #[test]
        fn fused_attention_with_bias_and_mask((inputs, mask, heads) in attention_case()) {
            gradcheck(|v| fused::attention(&v[0], &v[1], heads, Some(&v[2]), Some(&mask), false).out, &inputs)?;
        }

        #[test]
        fn fused_attention_plain((inputs, _, heads) in attention_case()) {
            gradcheck(|v| fused::attention(&v[0], &v[1], heads, None, None, false).out, &inputs[..2])?;
        }

        #[test]
        fn composed_attention_with_bias_and_mask((inputs, mask, heads) in attention_case()) {
            gradcheck(|v| composed::attention(&v[0], &v[1], heads, Some(&v[2]), Some(&mask), false).out, &inputs)?;
        }

        #[test]
        fn fused_matches_composed_in_f32((inputs, mask, heads) in attention_case(), use_bias in any::<bool>(), use_mask in any::<bool>()) {
            let inputs = if use_bias { &inputs[..] } else { &inputs[..2] };
            fused_vs_composed_f32(inputs, heads, use_mask.then_some(&mask)).map_err(TestCaseError::fail)?;
        }
    }

    /// `[q, k, v, bias]` with split heads → `[q, kv, bias]` in the projections' layout:
    /// `q` `[b, lq, h·dh]`, `kv` `[b, lk, 2·h·dh]` (each token's keys, then its values).
    fn packed_inputs(inputs: &[Tensor<f64>]) -> Vec<Tensor<f64>> {
        let (q, k, v) = (&inputs[0], &inputs[1], &inputs[2]);
        let [b, h, lq, dh] = q.shape().try_into().unwrap();
        let lk = k.shape()[2];
        let qp = Tensor::from_fn(&[b, lq, h * dh], |i| {
            let (bi, t, c) = (i / (lq * h * dh), i / (h * dh) % lq, i % (h * dh));
            q.at(&[bi, c / dh, t, c % dh])
        });
        let kv = Tensor::from_fn(&[b, lk, 2 * h * dh], |i| {
            let (bi, t, c) = (
                i / (lk * 2 * h * dh),
                i / (2 * h * dh) % lk,
                i % (2 * h * dh),
            );
            let (src, c) = if c < h * dh { (k, c) } else { (v, c - h * dh) };
            src.at(&[bi, c / dh, t, c % dh])
        });
        vec![qp, kv, inputs[3].clone()]
    }

    fn to_f32(t: &Tensor<f64>) -> Tensor<f32> {
        Tensor::from_vec(t.data().iter().map(|&x| x as f32).collect(), t.shape())
    }

    /// Runs both kernels in f32 on `[q, kv]` or `[q, kv, bias]` with `heads` heads and
    /// compares outputs, weights and every input gradient; `Err` names the largest difference.
    fn fused_vs_composed_f32(
        inputs: &[Tensor<f64>],
        heads: usize,
        mask: Option<&Tensor<bool>>,
    ) -> Result<(), String> {
        let run = |kernel: AttentionKernel| {
            let tape = Tape::<f32>::new();
            let v: Vec<Var<f32>> = inputs.iter().map(|t| tape.leaf(to_f32(t))).collect();
            let r = nn::attention::attention(kernel, &v[0], &v[1], heads, v.get(2), mask, true);
            let w = Tensor::from_fn(r.out.shape(), |i| ((i * 7) % 5) as f32 - 2.0);
            let grads = tape.backward(&r.out.mul(&tape.constant(w)).sum_all());
            let mut all = vec![r.out.value().clone(), r.weights.unwrap()];
            all.extend(v.iter().map(|x| grads.get_or_zeros(x)));
            all
        };
        let (a, b) = (run(AttentionKernel::Fused), run(AttentionKernel::Composed));
        for (x, y) in a.iter().zip(&b) {
            let scale = y.data().iter().fold(1.0f32, |m, v| m.max(v.abs()));
            let diff = x.max_abs_diff(y) as f32;
            if diff > 1e-5 * scale {
                return Err(format!(
                    "fused and composed differ by {diff} (scale {scale})"
                ));
            }
        }
        Ok(())
    }

    fn block_config(cross: bool, kernel: AttentionKernel) -> BlockConfig {
        BlockConfig {
            dim: 8,
            heads: 2,
            ffn: 12,
            activation: Activation::Gelu,
            kernel,
            cross,
            dropout: 0.0,
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(6))]

        #[test]
        fn multi_head_self_attention_with_bias_and_padding(
            x in (1..3usize, 2..5usize).prop_flat_map(|(n, l)| tensor_in(vec![n, l, 8], -1.5, 1.5)),
            bits in prop::collection::vec(prop::bool::weighted(0.25), 16),
            seed in 0..1000u64,
        ) {
            let mut store = ParamStore::new();
            let mha = MultiHeadAttention::new(&mut store, "attn", 8, 2, AttentionKernel::Fused, &mut rng(seed));
            let (n, l) = (x.shape()[0], x.shape()[1]);
            let padding = Tensor::from_fn(&[n, l], |i| bits[i % bits.len()]);
            let bias = Tensor::from_fn(&[n, 2, l, l], |i| ((i * 37) % 11) as f64 / 10.0 - 0.5);
            let mut inputs = vec![x, bias];
            inputs.extend(store.values());
            gradcheck(|v| {
                let p = Binding::from_vars(v[0].tape(), v[2..].to_vec(), Mode::Eval);
                mha.forward(&p, &v[0], AttentionArgs { bias: Some(&v[1]), key_padding: Some(&padding), ..Default::default() }).out
            }, &inputs)?;
        }

        #[test]
        fn multi_head_cross_attention(
            (x, m) in (1..3usize, 1..4usize, 1..5usize).prop_flat_map(|(n, lq, lk)| (tensor_in(vec![n, lq, 8], -1.5, 1.5), tensor_in(vec![n, lk, 8], -1.5, 1.5))),
            seed in 0..1000u64,
        ) {
            let mut store = ParamStore::new();
            let mha = MultiHeadAttention::new(&mut store, "attn", 8, 2, AttentionKernel::Fused, &mut rng(seed));
            let mut inputs = vec![x, m];
            inputs.extend(store.values());
            gradcheck(|v| {
                let p = Binding::from_vars(v[0].tape(), v[2..].to_vec(), Mode::Eval);
                mha.forward(&p, &v[0], AttentionArgs { memory: Some(&v[1]), ..Default::default() }).out
            }, &inputs)?;
        }

        #[test]
        fn block_over_any_axis(
            x in (1..3usize, 2..4usize, 2..4usize).prop_flat_map(|(b, n, t)| tensor_in(vec![b, n, t, 8], -1.5, 1.5)),
            axis in 1..3isize,
            seed in 0..1000u64,
        ) {
            let mut store = ParamStore::new();
            let block = AttentionBlock::new(&mut store, "blk", block_config(false, AttentionKernel::Fused), &mut rng(seed));
            check_layer(&store, x, Mode::Eval, |p, x| block.forward(p, x, axis, BlockArgs::default()).out)?;
        }

        /// Residual dropout in training: the pass's seed fixes the masks, so the block is a
        /// smooth function of its inputs for that seed.
        #[test]
        fn block_with_residual_dropout_in_training(
            x in (1..3usize, 2..4usize).prop_flat_map(|(n, t)| tensor_in(vec![n, t, 8], -1.5, 1.5)),
            seed in 0..1000u64,
        ) {
            let mut store = ParamStore::new();
            let config = BlockConfig { dropout: 0.3, ..block_config(false, AttentionKernel::Fused) };
            let block = AttentionBlock::new(&mut store, "blk", config, &mut rng(seed));
            check_layer(&store, x, Mode::Train { seed }, |p, x| block.forward(p, x, 1, BlockArgs::default()).out)?;
        }

        #[test]
        fn two_block_stack_with_cross_attention(
            (x, m) in (1..3usize, 2..4usize, 2..4usize).prop_flat_map(|(n, lq, lk)| (tensor_in(vec![n, lq, 8], -1.5, 1.5), tensor_in(vec![n, lk, 8], -1.5, 1.5))),
            seed in 0..1000u64,
        ) {
            let mut store = ParamStore::new();
            let first = AttentionBlock::new(&mut store, "dec.0", block_config(true, AttentionKernel::Fused), &mut rng(seed));
            let second = AttentionBlock::new(&mut store, "dec.1", block_config(true, AttentionKernel::Fused), &mut rng(seed + 1));
            let mut inputs = vec![x, m];
            inputs.extend(store.values());
            // Sample parameters: the stack has about 1.3k of them.
            let config = autograd::gradcheck::GradCheckConfig { max_elements_per_input: Some(12), ..Default::default() };
            gradcheck_with(|v| {
                let p = Binding::from_vars(v[0].tape(), v[2..].to_vec(), Mode::Eval);
                let args = BlockArgs { memory: Some(&v[1]), ..Default::default() };
                let h = first.forward(&p, &v[0], 1, args).out;
                second.forward(&p, &h, 1, args).out
            }, &inputs, &config)?;
        }
    }

    /// A pair of `[2, 2, lq|lk, dh]` blocks with a per-head bias broadcast over the batch, a
    /// key-padding mask and one fully masked row (batch 1, query 5).
    /// `[q, kv, bias]` with [`SIZED_HEADS`] heads (batch 2) and a mask that excludes every
    /// key of query row 5 in batch item 1.
    fn sized_case(lq: usize, lk: usize, dh: usize) -> (Vec<Tensor<f64>>, Tensor<bool>) {
        let mut r = rng(7);
        let (b, h) = (2, SIZED_HEADS);
        let inputs = packed_inputs(&[
            Tensor::randn(&[b, h, lq, dh], 1.0, &mut r),
            Tensor::randn(&[b, h, lk, dh], 1.0, &mut r),
            Tensor::randn(&[b, h, lk, dh], 1.0, &mut r),
            Tensor::randn(&[1, h, lq, lk], 1.0, &mut r),
        ]);
        let mask = Tensor::from_fn(&[b, 1, lq, lk], |i| {
            let (bi, qi, kj) = (i / (lq * lk), i / lk % lq, i % lk);
            (bi == 1 && qi == 5) || kj % 7 == 3
        });
        (inputs, mask)
    }

    /// Heads of [`sized_case`].
    const SIZED_HEADS: usize = 2;

    /// The fused kernel's paths (`(Lq, Lk, d_head)`): faer GEMMs with per-row exp (≥ 32 keys)
    /// and with one exp over the block (17–31 keys); the small register-blocked path (≤ 16
    /// keys; with d_head a multiple of its lane count, and not); and in f32 at d_head 16
    /// with ≤ 64 keys the AVX-512 path (where the CPU has it: long and short rows, at its
    /// 64-key limit, and one key past it, which is faer's again), with ≤ 256 keys the AVX2
    /// path (where the CPU has AVX2 and not AVX-512, or `RANKFORMER_KERNELS=avx2`: past 64
    /// keys, and at 257, one key past its limit, faer's again).
    const PATHS: [(usize, usize, usize); 10] = [
        (33, 40, 16),
        (9, 20, 16),
        (12, 12, 16),
        (8, 8, 16),
        (20, 16, 16),
        (8, 7, 5),
        (6, 64, 16),
        (7, 65, 16),
        (6, 257, 16),
        (9, 20, 8),
    ];

    /// CI runs this file again with `RANKFORMER_KERNELS=generic` and `=avx2` (`.ci/run`), so
    /// on an AVX-512 machine the checks below cover the generic and AVX2 f32 paths as well;
    /// this test makes sure that the switch took effect.
    #[test]
    fn the_kernel_switch_selects_the_path_asked_for() {
        let described = nn::attention::kernel_description();
        eprintln!("attention kernels: {described}");
        match std::env::var(nn::attention::KERNELS_ENV).as_deref() {
            Ok("generic") => assert!(described.starts_with("generic"), "{described}"),
            Ok("avx2") => assert!(
                described.starts_with("avx2") || described.contains("neither"),
                "{described}"
            ),
            _ => assert!(
                described.starts_with("avx512")
                    || described.starts_with("avx2") && described.contains("no AVX-512F")
                    || described.contains("neither"),
                "{described}"
            ),
        }
    }

    #[test]
    fn fused_attention_on_every_kernel_path() {
        for (lq, lk, dh) in PATHS {
            fused_attention_gradcheck(sized_case(lq, lk, dh));
        }
    }

    fn fused_attention_gradcheck((inputs, mask): (Vec<Tensor<f64>>, Tensor<bool>)) {
        let config = autograd::gradcheck::GradCheckConfig {
            max_elements_per_input: Some(40),
            ..Default::default()
        };
        gradcheck_with(
            |v| fused::attention(&v[0], &v[1], SIZED_HEADS, Some(&v[2]), Some(&mask), false).out,
            &inputs,
            &config,
        )
        .unwrap();
    }

    #[test]
    fn fused_matches_composed_in_f32_on_every_kernel_path() {
        for (lq, lk, dh) in PATHS {
            fused_path_matches_composed(sized_case(lq, lk, dh), dh);
        }
    }

    fn fused_path_matches_composed((inputs, mask): (Vec<Tensor<f64>>, Tensor<bool>), dh: usize) {
        fused_vs_composed_f32(&inputs, SIZED_HEADS, Some(&mask)).unwrap();
        let tape = Tape::<f32>::no_grad();
        let v: Vec<Var<f32>> = inputs.iter().map(|t| tape.constant(to_f32(t))).collect();
        let a = [
            fused::attention(&v[0], &v[1], SIZED_HEADS, Some(&v[2]), Some(&mask), false)
                .out
                .value()
                .clone(),
        ];
        // The fully masked query row (batch 1, row 5) is zero in every head.
        let out = &a[0];
        for c in 0..SIZED_HEADS * dh {
            assert_eq!(out.at(&[1, 5, c]), 0.0);
        }
    }

    /// Multi-head attention with the fused kernel (which reads heads in the projections'
    /// layout) and with the composed reference (which splits heads out): the same outputs,
    /// parameter gradients and, on a token grid, the same traced probabilities and value
    /// norms, in f32.
    #[test]
    fn multi_head_attention_kernels_agree_in_f32() {
        use nn::{GridAttentionOutput, TokenGrid};
        let (n, l, d, heads) = (3, 5, 32, 2);
        let mut r = rng(11);
        let x = Tensor::<f32>::randn(&[n, l, d], 1.0, &mut r);
        let bias = Tensor::<f32>::randn(&[n, heads, l, l], 0.5, &mut r);
        let padding = Tensor::from_fn(&[n, l], |i| i % 7 == 3);
        // Grid: tokens 0..11 placed in 3 sequences of 5 cells, the rest of the cells empty.
        let rows = 11;
        let row_cells: Vec<usize> = (0..rows).map(|t| t + t / 4).collect();
        let mut cell_rows = vec![0; n * l];
        let mut empty = vec![true; n * l];
        for (t, &c) in row_cells.iter().enumerate() {
            cell_rows[c] = t;
            empty[c] = false;
        }
        let grid = TokenGrid {
            n,
            len: l,
            cell_rows,
            row_cells,
        };
        let grid_padding = Tensor::from_vec(empty, &[n, l]);
        let tokens = Tensor::<f32>::randn(&[rows, d], 1.0, &mut r);
        let run = |kernel: AttentionKernel| {
            let mut store = ParamStore::<f32>::new();
            let mut mha = MultiHeadAttention::new(
                &mut store,
                "attn",
                d,
                heads,
                AttentionKernel::Fused,
                &mut rng(5),
            );
            mha.set_kernel(kernel);
            let tape = Tape::<f32>::new();
            let p = store.bind(&tape, Mode::Eval);
            let (xv, bv, tv) = (
                tape.leaf(x.clone()),
                tape.leaf(bias.clone()),
                tape.leaf(tokens.clone()),
            );
            let a = mha.forward(
                &p,
                &xv,
                AttentionArgs {
                    bias: Some(&bv),
                    key_padding: Some(&padding),
                    return_weights: true,
                    ..Default::default()
                },
            );
            let GridAttentionOutput { out, trace } =
                mha.forward_grid(&p, &tv, &grid, Some(&bv), &grid_padding, true);
            let loss = a.out.sum_all().add(&out.mul(&out).sum_all());
            let grads = p.gradients(&tape.backward(&loss));
            let trace = trace.unwrap();
            let mut all = vec![
                a.out.value().clone(),
                a.weights.unwrap(),
                out.value().clone(),
                trace.weights,
                trace.value_norms,
            ];
            all.extend(grads);
            all
        };
        let (fused, composed) = (run(AttentionKernel::Fused), run(AttentionKernel::Composed));
        assert_eq!(fused.len(), composed.len());
        for (i, (x, y)) in fused.iter().zip(&composed).enumerate() {
            assert_eq!(x.shape(), y.shape(), "item {i}");
            let scale = y.data().iter().fold(1.0f32, |m, v| m.max(v.abs()));
            let diff = x.max_abs_diff(y) as f32;
            assert!(
                diff <= 1e-5 * scale,
                "item {i}: kernels differ by {diff} (scale {scale})"
            );
        }
    }

    #[test]
    fn fully_masked_query_gives_zeros_and_no_gradient() {
        for kernel in [AttentionKernel::Fused, AttentionKernel::Composed] {
            let tape = Tape::<f64>::new();
            // One head of width 3: each of the 2 tokens' keys, then its values.
            let q = tape.leaf(Tensor::from_fn(&[1, 2, 3], |i| i as f64 * 0.3));
            let kv = tape.leaf(Tensor::from_fn(&[1, 2, 6], |i| {
                let (t, c) = (i / 6, i % 6);
                if c < 3 {
                    1.0 - (t * 3 + c) as f64 * 0.2
                } else {
                    (t * 3 + c - 3) as f64
                }
            }));
            // Query row 1 sees no key.
            let mask = Tensor::from_vec(vec![false, true, true, true], &[1, 1, 2, 2]);
            let r = nn::attention::attention(kernel, &q, &kv, 1, None, Some(&mask), true);
            assert_eq!(&r.out.value().data()[3..], &[0.0, 0.0, 0.0], "{kernel:?}");
            assert_eq!(r.weights.unwrap().data(), &[1.0, 0.0, 0.0, 0.0]);
            let grads = tape.backward(&r.out.sum_all());
            let gq = grads.get_or_zeros(&q);
            assert!(gq.all_finite());
            assert_eq!(&gq.data()[3..], &[0.0, 0.0, 0.0], "{kernel:?}");
        }
    }
}
