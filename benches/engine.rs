//! Engine micro-benchmarks on the machine's rayon pool (run with `RAYON_NUM_THREADS=2`):
//! matmul at 64³ and 256³, the batched 512 × (20×16 @ 16×20) product beside direct loops of
//! faer calls on the same buffers, a large elementwise op, and the model's permutes.
//!
//! `RAYON_NUM_THREADS=2 cargo bench --bench engine`

use std::hint::black_box;

use autograd::kernels::matmul::matmul;
use autograd::{Tape, Tensor};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use faer::linalg::matmul::matmul as faer_matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

// The CLI runs on mimalloc (see docs/dependencies in docs/engine.md); measure what it runs.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn random(shape: &[usize], seed: u64) -> Tensor<f32> {
    Tensor::randn(shape, 1.0, &mut ChaCha8Rng::seed_from_u64(seed))
}

fn square_matmul(c: &mut Criterion) {
    let mut group = c.benchmark_group("matmul");
    for n in [64usize, 256] {
        let (a, b) = (random(&[n, n], 1), random(&[n, n], 2));
        group.throughput(Throughput::Elements((2 * n * n * n) as u64));
        group.bench_function(format!("engine_{n}x{n}x{n}"), |bench| {
            bench.iter(|| black_box(matmul(&a, &b, false, false)))
        });
        group.bench_function(format!("faer_direct_{n}x{n}x{n}"), |bench| {
            let mut out = vec![0f32; n * n];
            bench.iter(|| {
                let dst = MatMut::from_row_major_slice_mut(&mut out, n, n);
                faer_matmul(
                    dst,
                    Accum::Replace,
                    a.as_mat(),
                    b.as_mat(),
                    1.0,
                    Par::rayon(0),
                );
                black_box(&out);
            })
        });
    }
    group.finish();
}

const BATCH: usize = 512;
const M: usize = 20;
const K: usize = 16;
const N: usize = 20;

fn one_product(a: &[f32], b: &[f32], dst: &mut [f32]) {
    let lhs = MatRef::from_row_major_slice(a, M, K);
    let rhs = MatRef::from_row_major_slice(b, K, N);
    let dst = MatMut::from_row_major_slice_mut(dst, M, N);
    faer_matmul(dst, Accum::Replace, lhs, rhs, 1.0, Par::Seq);
}

fn batched_matmul(c: &mut Criterion) {
    let (a, b) = (random(&[BATCH, M, K], 3), random(&[BATCH, K, N], 4));
    let mut group = c.benchmark_group("batched_matmul_512x20x16x20");
    group.throughput(Throughput::Elements((2 * BATCH * M * K * N) as u64));
    group.bench_function("engine_kernel", |bench| {
        bench.iter(|| black_box(matmul(&a, &b, false, false)))
    });
    let g = random(&[BATCH, M, N], 8);
    group.bench_function("engine_kernel_grad_lhs_a_bt", |bench| {
        bench.iter(|| black_box(matmul(&g, &b, false, true)))
    });
    group.bench_function("engine_kernel_grad_rhs_at_b", |bench| {
        bench.iter(|| black_box(matmul(&a, &g, true, false)))
    });
    group.bench_function("engine_var_forward", |bench| {
        let tape = Tape::<f32>::no_grad();
        let (av, bv) = (tape.constant(a.clone()), tape.constant(b.clone()));
        bench.iter(|| black_box(av.matmul(&bv)))
    });
    group.bench_function("faer_loop_serial", |bench| {
        let mut out = vec![0f32; BATCH * M * N];
        bench.iter(|| {
            for (i, dst) in out.chunks_mut(M * N).enumerate() {
                one_product(
                    &a.data()[i * M * K..][..M * K],
                    &b.data()[i * K * N..][..K * N],
                    dst,
                );
            }
            black_box(&out);
        })
    });
    group.bench_function("faer_loop_rayon", |bench| {
        let mut out = vec![0f32; BATCH * M * N];
        bench.iter(|| {
            out.par_chunks_mut(M * N).enumerate().for_each(|(i, dst)| {
                one_product(
                    &a.data()[i * M * K..][..M * K],
                    &b.data()[i * K * N..][..K * N],
                    dst,
                )
            });
            black_box(&out);
        })
    });
    group.bench_function("faer_loop_rayon_fresh_output", |bench| {
        bench.iter(|| {
            let mut out = vec![0f32; BATCH * M * N];
            out.par_chunks_mut(M * N).enumerate().for_each(|(i, dst)| {
                one_product(
                    &a.data()[i * M * K..][..M * K],
                    &b.data()[i * K * N..][..K * N],
                    dst,
                )
            });
            black_box(out);
        })
    });
    group.bench_function("engine_forward_backward", |bench| {
        bench.iter(|| {
            let tape = Tape::<f32>::new();
            let (av, bv) = (tape.leaf(a.clone()), tape.leaf(b.clone()));
            let loss = av.matmul(&bv).sum_all();
            black_box(tape.backward(&loss));
        })
    });
    group.finish();
}

fn elementwise(c: &mut Criterion) {
    const LEN: usize = 1 << 22;
    let (x, y) = (
        random(&[1024, LEN / 1024], 5),
        random(&[1024, LEN / 1024], 6),
    );
    let bias = random(&[LEN / 1024], 7);
    let tape = Tape::<f32>::no_grad();
    let (xv, yv, bv) = (
        tape.constant(x.clone()),
        tape.constant(y.clone()),
        tape.constant(bias),
    );
    let mut group = c.benchmark_group("elementwise_4M");
    group.throughput(Throughput::Bytes((3 * 4 * LEN) as u64));
    group.bench_function("mul_same_shape", |bench| {
        bench.iter(|| black_box(xv.mul(&yv)))
    });
    group.bench_function("add_broadcast_row", |bench| {
        bench.iter(|| black_box(xv.add(&bv)))
    });
    group.bench_function("plain_loop_mul", |bench| {
        bench.iter(|| {
            let out: Vec<f32> = x.data().iter().zip(y.data()).map(|(a, b)| a * b).collect();
            black_box(out)
        })
    });
    group.bench_function("gelu", |bench| bench.iter(|| black_box(xv.gelu())));
    group.finish();
}

/// The model's permutes: the spatial bias `[S·T, N, N, H] → [S·T, H, N, N]` of the
/// reference batch (`bench train`: 8 scenes × 8 frames, N = 54, 4 heads), and the attention
/// block's move of the frame axis of `[R, T, d]` tokens (150 agents, 8 frames, d = 64).
fn permute(c: &mut Criterion) {
    let mut group = c.benchmark_group("permute");
    for (name, shape, perm) in [
        (
            "bias_64x54x54x4_0312",
            vec![64, 54, 54, 4],
            vec![0, 3, 1, 2],
        ),
        ("tokens_150x8x64_102", vec![150, 8, 64], vec![1, 0, 2]),
    ] {
        let x = random(&shape, 8);
        group.throughput(Throughput::Bytes((2 * 4 * x.numel()) as u64));
        group.bench_function(name, |bench| {
            bench.iter(|| black_box(autograd::kernels::layout::permute(&x, &perm)))
        });
    }
    group.finish();
}

criterion_group!(benches, square_matmul, batched_matmul, elementwise, permute);
criterion_main!(benches);
