//! Optimiser, clipping, schedule and weights on disk.

use std::collections::BTreeMap;

use autograd::{Tape, Tensor};
use nn::optim::{AdamW, AdamWConfig, LrSchedule, clip_grad_norm};
use nn::weights::{
    Stored, WeightsError, load_safetensors, read_metadata, read_tensors, save_safetensors,
    save_tensors_as,
};
use nn::{
    Activation, AttentionBlock, AttentionKernel, BlockArgs, BlockConfig, Mlp, Mode, ParamStore,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn block_model(seed: u64) -> (ParamStore<f32>, Vec<AttentionBlock>) {
    let mut store = ParamStore::new();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let config = BlockConfig {
        dim: 16,
        heads: 4,
        ffn: 32,
        activation: Activation::Relu,
        kernel: AttentionKernel::Fused,
        cross: false,
        dropout: 0.0,
    };
    let blocks = (0..2)
        .map(|i| {
            AttentionBlock::new(
                &mut store,
                &format!("encoder.layers.{i}.temporal"),
                config,
                &mut rng,
            )
        })
        .collect();
    (store, blocks)
}

fn run(store: &ParamStore<f32>, blocks: &[AttentionBlock], x: &Tensor<f32>) -> Tensor<f32> {
    let tape = Tape::no_grad();
    let p = store.bind(&tape, Mode::Eval);
    let mut h = tape.constant(x.clone());
    for b in blocks {
        h = b.forward(&p, &h, 1, BlockArgs::default()).out;
    }
    h.value().clone()
}

fn temp_path(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("rankformer-nn-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn the_same_weights_and_metadata_always_give_the_same_file() {
    // The metadata passes through a HashMap inside `safetensors`, whose order differs per map:
    // several keys and several saves would expose any order left in the header.
    let (store, _) = block_model(3);
    let meta: BTreeMap<String, String> = (0..6)
        .map(|i| (format!("key.{i}"), format!("value {i}")))
        .collect();
    let first = temp_path("same-a.safetensors");
    save_safetensors(&store, &first, &meta).unwrap();
    let want = std::fs::read(&first).unwrap();
    for round in 0..5 {
        let again = temp_path(&format!("same-{round}.safetensors"));
        save_safetensors(&store, &again, &meta).unwrap();
        assert_eq!(
            std::fs::read(&again).unwrap(),
            want,
            "save {round} wrote other bytes"
        );
    }
    let (mut other, _) = block_model(4);
    assert_eq!(load_safetensors(&mut other, &first).unwrap(), meta);
}

#[test]
fn save_load_round_trip_reproduces_outputs_bit_for_bit() {
    let (store, blocks) = block_model(1);
    let x = Tensor::randn(&[3, 5, 16], 1.0, &mut ChaCha8Rng::seed_from_u64(9));
    let before = run(&store, &blocks, &x);
    let path = temp_path("model.safetensors");
    let meta = BTreeMap::from([("config".to_string(), r#"{"d_model":16}"#.to_string())]);
    save_safetensors(&store, &path, &meta).unwrap();

    let (mut other, other_blocks) = block_model(2);
    assert_ne!(
        run(&other, &other_blocks, &x).data(),
        before.data(),
        "different seeds must differ"
    );
    let loaded_meta = load_safetensors(&mut other, &path).unwrap();
    assert_eq!(loaded_meta, meta);
    assert_eq!(read_metadata(&path).unwrap(), meta);
    let after = run(&other, &other_blocks, &x);
    let same_bits = before
        .data()
        .iter()
        .zip(after.data())
        .all(|(a, b)| a.to_bits() == b.to_bits());
    assert!(same_bits, "outputs after loading differ");
    assert!(
        store
            .iter()
            .any(|p| p.name == "encoder.layers.0.temporal.attn.q.weight")
    );
}

#[test]
fn mismatched_load_names_every_mismatch() {
    let (store, _) = block_model(1);
    let path = temp_path("mismatch.safetensors");
    save_safetensors(&store, &path, &BTreeMap::new()).unwrap();
    // A model with one extra parameter, one renamed and one of another shape.
    let mut other = ParamStore::<f32>::new();
    for p in store.iter() {
        let (name, value) = match p.name.as_str() {
            "encoder.layers.0.temporal.ln1.weight" => (
                "encoder.layers.0.temporal.ln1.gain".to_string(),
                p.value.clone(),
            ),
            "encoder.layers.1.temporal.attn.o.bias" => (p.name.clone(), Tensor::zeros(&[17])),
            _ => (p.name.clone(), p.value.clone()),
        };
        other.add(name, value, p.decay);
    }
    other.add("decoder.extra", Tensor::zeros(&[2, 2]), true);
    let before = other.values();
    let err = load_safetensors(&mut other, &path).unwrap_err();
    let WeightsError::Mismatch {
        missing,
        unexpected,
        misshaped,
        ..
    } = &err
    else {
        panic!("expected a mismatch, got {err}");
    };
    assert_eq!(
        missing,
        &["encoder.layers.0.temporal.ln1.gain", "decoder.extra"]
    );
    assert_eq!(unexpected, &["encoder.layers.0.temporal.ln1.weight"]);
    assert_eq!(
        misshaped,
        &[(
            "encoder.layers.1.temporal.attn.o.bias".to_string(),
            vec![17],
            vec![16]
        )]
    );
    let text = err.to_string();
    assert!(
        text.contains("mismatch.safetensors")
            && text.contains("missing: encoder.layers.0.temporal.ln1.gain, decoder.extra"),
        "{text}"
    );
    // Nothing was overwritten.
    assert!(other.values().iter().zip(&before).all(|(a, b)| a == b));
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(32))]
    /// Half-precision files hold every value to f16's rounding: within half a unit in the
    /// last place (relative 2⁻¹¹) for normal values, within 2⁻²⁵ absolute below them.
    #[test]
    fn half_precision_files_round_each_value_to_nearest(
        values in proptest::collection::vec(-60000.0f32..60000.0, 1..40),
        scale in proptest::prelude::prop_oneof![proptest::prelude::Just(1.0f32), proptest::prelude::Just(1e-4f32), proptest::prelude::Just(1e-7f32)],
    ) {
        let values: Vec<f32> = values.iter().map(|v| v * scale).collect();
        let n = values.len();
        let tensor = Tensor::from_vec(values.clone(), &[n]);
        let path = temp_path(&format!("half-{n}-{}.safetensors", values[0].to_bits()));
        let meta = BTreeMap::from([("config".to_string(), "x".to_string())]);
        save_tensors_as(&[("w", &tensor)], &path, &meta, Stored::F16).unwrap();
        let back = read_tensors(&path).unwrap();
        proptest::prop_assert_eq!(&back.metadata, &meta);
        let read = back.tensors["w"].data().to_vec();
        for (v, r) in values.iter().zip(&read) {
            let bound = (v.abs() * 2f32.powi(-11)).max(2f32.powi(-25));
            proptest::prop_assert!((v - r).abs() <= bound, "{v} read back as {r}");
        }
        proptest::prop_assert_eq!(std::fs::metadata(&path).unwrap().len() as usize, header_len(&path) + 8 + 2 * n);
    }
}

/// The JSON header's length of a safetensors file.
fn header_len(path: &std::path::Path) -> usize {
    let bytes = std::fs::read(path).unwrap();
    u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize
}

#[test]
fn half_precision_keeps_what_it_can_hold_exactly_and_refuses_what_it_cannot() {
    let exact = Tensor::from_vec(vec![0.5f32, -2.0, 1024.0, 0.099_975_586, 65504.0], &[5]);
    let path = temp_path("half-exact.safetensors");
    save_tensors_as(&[("w", &exact)], &path, &BTreeMap::new(), Stored::F16).unwrap();
    assert_eq!(
        read_tensors(&path).unwrap().tensors["w"].data(),
        exact.data()
    );
    let big = Tensor::from_vec(vec![1.0f32, 70000.0], &[2]);
    let path = temp_path("half-big.safetensors");
    let err = save_tensors_as(&[("big", &big)], &path, &BTreeMap::new(), Stored::F16)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("`big`") && err.contains("flat index 1") && err.contains("half precision"),
        "{err}"
    );
    assert!(
        !path.exists(),
        "nothing is written when a value does not fit"
    );
}

#[test]
fn corrupt_file_is_a_format_error_naming_the_file() {
    let path = temp_path("corrupt.safetensors");
    std::fs::write(&path, b"not a safetensors file").unwrap();
    let (mut store, _) = block_model(1);
    let err = load_safetensors(&mut store, &path).unwrap_err();
    assert!(matches!(err, WeightsError::Format { .. }), "{err}");
    assert!(err.to_string().contains("corrupt.safetensors"));
}

#[test]
fn a_device_or_directory_is_refused_before_it_is_read() {
    let (mut store, _) = block_model(1);
    // `/dev/zero` never ends: reading it whole would exhaust memory.
    let err = load_safetensors(&mut store, std::path::Path::new("/dev/zero"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("/dev/zero") && err.contains("not a regular file"),
        "{err}"
    );
    let err = load_safetensors(&mut store, &std::env::temp_dir()).unwrap_err();
    assert!(err.to_string().contains("not a regular file"), "{err}");
}

#[test]
fn adamw_first_steps_match_the_closed_form() {
    // One decayed weight and one bias; gradient g = 2w (loss w²) for both.
    let mut store = ParamStore::<f32>::new();
    let w = store.add("w", Tensor::from_vec(vec![1.0], &[1]), true);
    let b = store.add("b", Tensor::from_vec(vec![1.0], &[1]), false);
    let config = AdamWConfig {
        weight_decay: 0.1,
        ..Default::default()
    };
    let mut opt = AdamW::new(config, &store);
    let lr = 0.01;
    let grads = vec![
        Tensor::from_vec(vec![2.0], &[1]),
        Tensor::from_vec(vec![2.0], &[1]),
    ];
    opt.update(&mut store, &grads, lr);
    // Step 1: m̂ = g, v̂ = g², update = lr·g/(|g| + ε) ≈ lr.
    let step = lr * 2.0 / (2.0 + 1e-8);
    assert!((store.get(w).item() as f64 - ((1.0 - lr * 0.1) - step)).abs() < 1e-7);
    assert!((store.get(b).item() as f64 - (1.0 - step)).abs() < 1e-7);
}

#[test]
fn adamw_masked_update_leaves_frozen_parameters_and_moments_alone() {
    let mut store = ParamStore::<f32>::new();
    let frozen = store.add("frozen", Tensor::from_vec(vec![1.0, -2.0], &[2]), true);
    let live = store.add("live", Tensor::from_vec(vec![1.0], &[1]), true);
    let config = AdamWConfig {
        weight_decay: 0.1,
        ..Default::default()
    };
    let mut masked = AdamW::new(config.clone(), &store);
    let grads = vec![
        Tensor::from_vec(vec![3.0, 3.0], &[2]),
        Tensor::from_vec(vec![2.0], &[1]),
    ];
    let mut a = store.clone();
    for _ in 0..3 {
        masked.update_masked(&mut a, &grads, 0.01, &[false, true]);
    }
    // Frozen: bit-identical value (no step, no decay) and zero moments.
    assert_eq!(a.get(frozen).data(), &[1.0, -2.0]);
    let (_, m, v) = masked.moments().next().unwrap();
    assert!(m.iter().chain(v).all(|&x| x == 0.0));
    // Live: exactly what an unmasked optimiser over that parameter alone does.
    let mut alone = ParamStore::<f32>::new();
    let only = alone.add("live", Tensor::from_vec(vec![1.0], &[1]), true);
    let mut plain = AdamW::new(config, &alone);
    for _ in 0..3 {
        plain.update(&mut alone, &grads[1..], 0.01);
    }
    assert_eq!(a.get(live).item(), alone.get(only).item());
    assert!(a.get(live).item() < 1.0);
}

#[test]
fn adamw_resumed_from_serialised_state_continues_exactly() {
    let target = Tensor::<f32>::from_fn(&[8, 3], |i| (i as f32 * 0.37).sin());
    let x = Tensor::<f32>::from_fn(&[8, 4], |i| (i as f32 * 0.11).cos());
    let make = || {
        let mut store = ParamStore::new();
        let mlp = Mlp::new(
            &mut store,
            "mlp",
            &[4, 8, 3],
            Activation::Tanh,
            &mut ChaCha8Rng::seed_from_u64(3),
        );
        (store, mlp)
    };
    let schedule = LrSchedule {
        base: 0.05,
        warmup: 3,
        total: 40,
        final_fraction: 0.1,
    };
    let train =
        |store: &mut ParamStore<f32>, mlp: &Mlp, opt: &mut AdamW, steps: std::ops::Range<u64>| {
            let mut last = 0.0;
            for s in steps {
                let tape = Tape::new();
                let p = store.bind(&tape, Mode::Eval);
                let loss = mlp
                    .forward(&p, &tape.constant(x.clone()))
                    .mse(&tape.constant(target.clone()));
                last = loss.value().item();
                let mut grads = p.gradients(&tape.backward(&loss));
                clip_grad_norm(&mut grads, 1.0);
                drop(p);
                opt.update(store, &grads, schedule.at(s));
            }
            last
        };
    let (mut a, mlp) = make();
    let mut opt_a = AdamW::new(AdamWConfig::default(), &a);
    let first = train(&mut a, &mlp, &mut opt_a, 1..2);
    let final_a = train(&mut a, &mlp, &mut opt_a, 2..41);
    assert!(final_a < 0.3 * first, "loss {first} → {final_a}");

    let (mut b, mlp_b) = make();
    let mut opt_b = AdamW::new(AdamWConfig::default(), &b);
    train(&mut b, &mlp_b, &mut opt_b, 1..21);
    let saved = serde_json::to_string(&opt_b).unwrap();
    let path = temp_path("resume.safetensors");
    save_safetensors(&b, &path, &BTreeMap::new()).unwrap();
    let (mut c, mlp_c) = make();
    load_safetensors(&mut c, &path).unwrap();
    let mut opt_c: AdamW = serde_json::from_str(&saved).unwrap();
    opt_c.check_matches(&c).unwrap();
    train(&mut c, &mlp_c, &mut opt_c, 21..41);
    assert_eq!(
        a.values(),
        c.values(),
        "a resumed run must end where an uninterrupted one does"
    );
}

#[test]
fn optimiser_state_from_another_model_is_rejected() {
    let (store, _) = block_model(1);
    let opt = AdamW::new(AdamWConfig::default(), &store);
    let mut small = ParamStore::<f32>::new();
    small.add("w", Tensor::zeros(&[2]), true);
    let err = opt.check_matches(&small).unwrap_err();
    assert!(err.contains("parameters"), "{err}");
}

#[test]
fn clipping_scales_to_the_maximum_norm() {
    let mut grads = vec![
        Tensor::from_vec(vec![3.0f32], &[1]),
        Tensor::from_vec(vec![4.0f32], &[1]),
    ];
    let norm = clip_grad_norm(&mut grads, 1.0);
    assert!((norm - 5.0).abs() < 1e-12);
    assert!((grads[0].item() - 0.6).abs() < 1e-6 && (grads[1].item() - 0.8).abs() < 1e-6);
    let mut small = vec![Tensor::from_vec(vec![0.1f32], &[1])];
    clip_grad_norm(&mut small, 1.0);
    assert_eq!(small[0].item(), 0.1);
}
