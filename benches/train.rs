//! One RankFormer training step (forward, loss, backward, clipping, AdamW; as training runs
//! it, the batch in two shards side by side, and on one tape) and one inference forward,
//! reference config, on the fixed batch of `rankformer bench train`: 8 zara1
//! training windows evenly spaced in the file-sorted list (needs `RANKFORMER_DATA`; without
//! it the batch comes from the built-in simulator, which it says).
//!
//! `RAYON_NUM_THREADS=2 cargo bench --bench train`

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use rankformer::Decode;
use rankformer::bench::{TrainBencher, bench_batch, bench_shards, simulator_windows};
use trajdata::eth_ucy::{Part, read_part};
use trajdata::scene::SceneConfig;
use trajdata::window::{WindowConfig, windows};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn bencher() -> TrainBencher {
    if let Some(root) = std::env::var_os(trajdata::DATA_ENV) {
        let root = PathBuf::from(root).join("eth_ucy");
        let recs =
            read_part(&root, "zara1", Part::Train).expect("zara1 train under RANKFORMER_DATA");
        let w = windows(&recs, &WindowConfig::default()).expect("zara1 windows");
        let b = bench_batch(&w, 8, &SceneConfig::default());
        eprintln!(
            "zara1 bench batch: {} scenes, {} agents, {} targets",
            b.scenes,
            b.agent_mask.iter().filter(|&&m| m).count(),
            b.target.iter().filter(|&&t| t).count()
        );
        let config = rankformer::ModelConfig::default();
        let shards = bench_shards(&w, 8, &SceneConfig::default(), &config, 2);
        TrainBencher::with_shards(&config, &b, &shards)
    } else {
        eprintln!("RANKFORMER_DATA unset: benchmarking on simulator windows, not zara1");
        let (w, config, scene) = simulator_windows();
        let shards = bench_shards(&w, 8, &scene, &config, 2);
        TrainBencher::with_shards(&config, &bench_batch(&w, 8, &scene), &shards)
    }
}

fn train_step(c: &mut Criterion) {
    let mut b = bencher();
    let mut group = c.benchmark_group("rankformer");
    group.sample_size(20);
    group.bench_function("train_step_targets", |bench| {
        bench.iter(|| black_box(b.sharded_step(Decode::Targets)))
    });
    group.bench_function("train_step_targets_one_tape", |bench| {
        bench.iter(|| black_box(b.train_step(Decode::Targets)))
    });
    group.bench_function("train_step_all_agents", |bench| {
        bench.iter(|| black_box(b.sharded_step(Decode::All)))
    });
    group.bench_function("inference_all_agents", |bench| {
        bench.iter(|| black_box(b.inference(Decode::All)))
    });
    group.finish();
}

criterion_group!(benches, train_step);
criterion_main!(benches);
