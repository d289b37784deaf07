//! Tape behaviour: accumulation, no-grad, detach, per-step graphs, determinism across thread
//! counts and the messages shape errors carry.

use autograd::{Tape, Tensor};

#[test]
fn gradients_accumulate_over_repeated_uses() {
    let tape = Tape::<f64>::new();
    let x = tape.leaf(Tensor::from_vec(vec![1.0, -2.0, 3.0], &[3]));
    // y = Σ (x·x + x + x) → dy/dx = 2x + 2
    let y = x.mul(&x).add(&x).add(&x).sum_all();
    let grads = tape.backward(&y);
    assert_eq!(grads.get(&x).unwrap().data(), &[4.0, -2.0, 8.0]);
}

#[test]
fn no_grad_tape_records_nothing() {
    let tape = Tape::<f32>::no_grad();
    let w = tape.leaf(Tensor::ones(&[4, 4]));
    let x = tape.constant(Tensor::ones(&[2, 4]));
    let y = x.matmul(&w).relu().sum_all();
    assert_eq!(tape.len(), 0);
    assert!(!y.requires_grad());
    assert_eq!(y.value().item(), 32.0);
}

#[test]
fn constants_record_nothing_and_detach_stops_gradients() {
    let tape = Tape::<f64>::new();
    let c = tape.constant(Tensor::full(&[2], 3.0));
    let _ = c.exp().sum_all();
    assert_eq!(
        tape.len(),
        0,
        "an all-constant expression must not touch the tape"
    );
    let x = tape.leaf(Tensor::full(&[2], 2.0));
    // y = x · detach(x): gradient is detach(x) only, 2 not 4.
    let y = x.mul(&x.detach()).sum_all();
    let grads = tape.backward(&y);
    assert_eq!(grads.get(&x).unwrap().data(), &[2.0, 2.0]);
}

#[test]
fn unused_leaf_has_no_gradient() {
    let tape = Tape::<f64>::new();
    let x = tape.leaf(Tensor::ones(&[2]));
    let unused = tape.leaf(Tensor::ones(&[3]));
    let grads = tape.backward(&x.sum_all());
    assert!(grads.get(&unused).is_none());
    assert_eq!(grads.get_or_zeros(&unused).data(), &[0.0; 3]);
}

#[test]
fn parameters_persist_while_each_step_graph_is_dropped() {
    let mut w = Tensor::<f32>::from_vec(vec![0.5, -0.5, 1.0, 2.0], &[2, 2]);
    let x = Tensor::<f32>::from_vec(vec![1.0, 2.0, 3.0, 4.0], &[2, 2]);
    let target = Tensor::<f32>::zeros(&[2, 2]);
    let mut nodes_per_step = None;
    let mut first_loss = None;
    let mut loss_value = 0.0;
    for _ in 0..3000 {
        let tape = Tape::new();
        let wv = tape.leaf(w.clone());
        let loss = tape
            .constant(x.clone())
            .matmul(&wv)
            .mse(&tape.constant(target.clone()));
        loss_value = loss.value().item();
        first_loss.get_or_insert(loss_value);
        let grads = tape.backward(&loss);
        let g = grads.get(&wv).unwrap().clone();
        // Same graph size every step: nothing leaks from one step into the next.
        assert_eq!(*nodes_per_step.get_or_insert(tape.len()), tape.len());
        drop((grads, loss, wv, tape));
        // Once the step's graph is gone the parameter's storage is ours alone again, so the
        // update below writes in place.
        assert_eq!(w.storage_refs(), 1);
        w.data_mut()
            .iter_mut()
            .zip(g.data())
            .for_each(|(w, g)| *w -= 0.01 * g);
    }
    assert!(loss_value < 1e-3 * first_loss.unwrap(), "{loss_value}");
}

#[test]
fn results_do_not_depend_on_thread_count() {
    let a = Tensor::<f32>::from_fn(&[64, 96, 48], |i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0);
    let b = Tensor::<f32>::from_fn(&[48, 80], |i| ((i * 104729) % 1000) as f32 / 500.0 - 1.0);
    let gamma = Tensor::<f32>::from_fn(&[80], |i| 1.0 + i as f32 / 100.0);
    let beta = Tensor::<f32>::zeros(&[80]);
    let run = || {
        let tape = Tape::new();
        let (av, bv) = (tape.leaf(a.clone()), tape.leaf(b.clone()));
        let (gv, bev) = (tape.leaf(gamma.clone()), tape.leaf(beta.clone()));
        let y = av
            .matmul(&bv)
            .layer_norm(&gv, &bev, 1e-5)
            .softmax(-1)
            .sum(&[0], false)
            .tanh();
        let loss = y.mul(&y).mean_all();
        let grads = tape.backward(&loss);
        (
            loss.value().clone(),
            grads.get(&av).unwrap().clone(),
            grads.get(&bv).unwrap().clone(),
            grads.get(&gv).unwrap().clone(),
        )
    };
    let pool = |n| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
    };
    let one = pool(1).install(run);
    let two = pool(2).install(run);
    assert_eq!(one.0.data(), two.0.data());
    assert_eq!(one.1.data(), two.1.data());
    assert_eq!(one.2.data(), two.2.data());
    assert_eq!(one.3.data(), two.3.data());
}

#[test]
#[should_panic(expected = "add: shapes [2, 3] and [2, 4] do not broadcast")]
fn broadcast_error_names_op_and_shapes() {
    let tape = Tape::<f32>::new();
    let _ = tape
        .leaf(Tensor::zeros(&[2, 3]))
        .add(&tape.leaf(Tensor::zeros(&[2, 4])));
}

#[test]
#[should_panic(expected = "matmul: inner dimensions differ for [3, 2] @ [3, 2]")]
fn matmul_error_names_shapes() {
    let tape = Tape::<f32>::new();
    let _ = tape
        .leaf(Tensor::zeros(&[3, 2]))
        .matmul(&tape.leaf(Tensor::zeros(&[3, 2])));
}

#[test]
#[should_panic(expected = "layer_norm: gamma [3] and beta [4] must both be [4] for input [2, 4]")]
fn layer_norm_error_names_shapes() {
    let tape = Tape::<f32>::new();
    let x = tape.leaf(Tensor::zeros(&[2, 4]));
    let _ = x.layer_norm(
        &tape.leaf(Tensor::ones(&[3])),
        &tape.leaf(Tensor::zeros(&[4])),
        1e-5,
    );
}

#[test]
fn fully_masked_softmax_row_is_zero_with_zero_gradient() {
    let tape = Tape::<f64>::new();
    let x = tape.leaf(Tensor::from_vec(vec![1.0, 2.0, 3.0, 4.0], &[2, 2]));
    let mask = Tensor::from_vec(vec![false, false, true, true], &[2, 2]);
    let p = x.masked_fill(&mask, f64::NEG_INFINITY).softmax(-1);
    assert_eq!(&p.value().data()[2..], &[0.0, 0.0]);
    let w = tape.constant(Tensor::from_vec(vec![1.0, -1.0, 5.0, 7.0], &[2, 2]));
    let grads = tape.backward(&p.mul(&w).sum_all());
    let g = grads.get(&x).unwrap();
    assert!(g.all_finite());
    assert_eq!(&g.data()[2..], &[0.0, 0.0]);
}

#[test]
fn argmax_and_argmin_have_no_gradient_and_pick_the_first_extremum() {
    let tape = Tape::<f32>::new();
    let x = tape.leaf(Tensor::from_vec(
        vec![1.0, 5.0, 5.0, -3.0, 0.0, -3.0],
        &[2, 3],
    ));
    assert_eq!(x.argmax(-1).data(), &[1, 1]);
    assert_eq!(x.argmin(1).data(), &[0, 0]);
    assert_eq!(x.argmax(0).data(), &[0, 0, 0]);
}

#[test]
#[should_panic(expected = "belongs to another tape")]
fn reading_the_gradient_of_another_tapes_variable_panics() {
    let (a, b) = (Tape::<f64>::new(), Tape::<f64>::new());
    let x = a.leaf(Tensor::from_vec(vec![1.0, 2.0], &[2]));
    let y = b.leaf(Tensor::from_vec(vec![3.0, 4.0], &[2]));
    let g = a.backward(&x.sum_all());
    assert_eq!(g.get(&x).unwrap().data(), &[1.0, 1.0]);
    // Node 0 on tape b is y; without the check it would read x's gradient.
    let _ = g.get(&y);
}
