//! The attention core at the model's shapes (the same shapes and inputs as
//! `rankformer bench attention` and PyTorch's `bench_attention.py`), forward and
//! forward+backward, fused kernel and composed reference.
//!
//! `RAYON_NUM_THREADS=2 cargo bench --bench attention`

use std::hint::black_box;

use autograd::{Tape, Tensor, Var};
use criterion::{Criterion, criterion_group, criterion_main};
use nn::AttentionKernel;
use nn::attention::attention;
use nn::bench::ATTENTION_SHAPES;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn attention_shapes(c: &mut Criterion) {
    for shape in &ATTENTION_SHAPES {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        // The layout the model runs: `q` `[batch, L, heads · d_head]`, `kv` `[batch, L,
        // 2 · heads · d_head]`.
        let width = shape.heads * shape.head_dim;
        let qkv: Vec<Tensor<f32>> = [width, 2 * width]
            .into_iter()
            .map(|w| Tensor::randn(&[shape.batch, shape.len, w], 1.0, &mut rng))
            .collect();
        let bias = shape.bias.then(|| {
            Tensor::<f32>::randn(
                &[shape.batch, shape.heads, shape.len, shape.len],
                1.0,
                &mut rng,
            )
        });
        let grad = Tensor::<f32>::randn(&[shape.batch, shape.len, width], 1.0, &mut rng);
        let mut group = c.benchmark_group(format!("attention_{}", shape.name));
        group.sample_size(20);
        for (kernel, label) in [
            (AttentionKernel::Fused, "fused"),
            (AttentionKernel::Composed, "composed"),
        ] {
            for backward in [false, true] {
                let name = format!(
                    "{label}_{}",
                    if backward {
                        "forward_backward"
                    } else {
                        "forward"
                    }
                );
                group.bench_function(name, |b| {
                    b.iter(|| {
                        let tape = if backward {
                            Tape::new()
                        } else {
                            Tape::no_grad()
                        };
                        let v: Vec<Var<f32>> = qkv
                            .iter()
                            .chain(bias.as_ref())
                            .map(|t| tape.leaf(t.clone()))
                            .collect();
                        let out =
                            attention(kernel, &v[0], &v[1], shape.heads, v.get(2), None, false).out;
                        if backward {
                            black_box(tape.backward_from(&out, grad.clone()));
                        }
                        black_box(out);
                    })
                });
            }
        }
        group.finish();
    }
}

criterion_group!(benches, attention_shapes);
criterion_main!(benches);
