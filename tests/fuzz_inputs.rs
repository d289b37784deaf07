//! A standing fuzz campaign over every library reader and parser a user's file reaches:
//! ETH/UCY text, generic and UTE CSV, the config TOML, safetensors checkpoints and the
//! plain-track entry point ([`Predictor::predict`]). Each campaign mutates seed inputs with a
//! fixed seed (bit flips, interesting bytes, truncations, deletions, duplications, extreme
//! numbers, splices of two inputs, repeated and swapped lines) and runs the whole path on
//! whatever is accepted (windows, scenes, a model's forward pass). Every outcome must be `Ok`
//! or a typed error: a panic fails the test and the input is written under
//! `target/fuzz-failures/`; an abort fails it too, by ending the process.
//!
//! `cargo test` runs about 8000 inputs (the seeded corpus; about a minute, most of it the
//! checkpoint campaign). A longer campaign, twenty times as many:
//! `RANKFORMER_FUZZ_SCALE=20 cargo test --release --test fuzz_inputs -- --nocapture`
//! (`RANKFORMER_FUZZ_SEED` picks another sequence; `docs/fuzzing.md` has the counts). With
//! `RANKFORMER_DATA` set, slices of the real ETH/UCY and UTE files join the seeds.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::Instant;

use nn::ParamStore;
use rand::{RngExt, SeedableRng};

#[path = "common/mutator.rs"]
mod mutator;
use mutator::Mutator;
use rand_chacha::ChaCha8Rng;
use rankformer::predict::predict_windows;
use rankformer::predictor::{Observation, Predictor};
use rankformer::train::RunConfig;
use rankformer::train::checkpoint::{load_model, save_weights};
use rankformer::{Decode, ModelConfig, RankFormer};
use trajdata::Recording;
use trajdata::csv_reader::{Column, CsvConfig, read_csv};
use trajdata::scene::SceneConfig;
use trajdata::ute::{UteColumns, read_ute, read_ute_pixels};
use trajdata::window::{WindowConfig, windows_of};

/// Inputs of a campaign: `default` times `RANKFORMER_FUZZ_SCALE` (1 unless set).
fn cases(default: usize) -> usize {
    let scale: usize = std::env::var("RANKFORMER_FUZZ_SCALE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    default * scale
}

fn fuzz_seed() -> u64 {
    std::env::var("RANKFORMER_FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0x5EED)
}

/// What a campaign saw.
#[derive(Debug, Default)]
struct Tally {
    accepted: usize,
    refused: usize,
    panicked: Vec<(usize, String, PathBuf)>,
}

thread_local! {
    /// Set while this thread runs a campaign's inputs: their panics are counted, not printed.
    static IN_CAMPAIGN: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Installs (once per process) a panic hook that stays silent on campaign threads and
/// prints as the default hook does everywhere else (the test harness's own failures).
fn quiet_panics_in_campaigns() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !IN_CAMPAIGN.get() {
                default(info);
            }
        }));
    });
}

/// Runs `n` mutated inputs of `seeds` through `target` (which returns whether the input was
/// accepted); fails naming the first panic and where its input was saved.
fn campaign(name: &str, seeds: &[Vec<u8>], n: usize, mut target: impl FnMut(&[u8]) -> bool) {
    assert!(!seeds.is_empty(), "{name}: no seed input");
    let mut m = Mutator::new(fuzz_seed() ^ name.bytes().map(u64::from).sum::<u64>());
    let mut tally = Tally::default();
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("../fuzz-failures");
    let start = Instant::now();
    quiet_panics_in_campaigns();
    IN_CAMPAIGN.set(true);
    for i in 0..n + seeds.len() {
        // The seeds themselves first, unmutated.
        let input = if i < seeds.len() {
            seeds[i].clone()
        } else {
            let (a, b) = (m.below(seeds.len()), m.below(seeds.len()));
            m.mutate(&seeds[a], &seeds[b])
        };
        match catch_unwind(AssertUnwindSafe(|| target(&input))) {
            Ok(true) => tally.accepted += 1,
            Ok(false) => tally.refused += 1,
            Err(payload) => {
                let message = payload
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                std::fs::create_dir_all(&dir).unwrap();
                let path = dir.join(format!("{name}-{i}.bin"));
                std::fs::write(&path, &input).unwrap();
                tally.panicked.push((i, message, path));
            }
        }
    }
    IN_CAMPAIGN.set(false);
    eprintln!(
        "fuzz {name}: {} inputs ({} seeds) in {:.1} s: {} accepted, {} refused with an error, {} panics",
        n + seeds.len(),
        seeds.len(),
        start.elapsed().as_secs_f64(),
        tally.accepted,
        tally.refused,
        tally.panicked.len()
    );
    if let Some((i, message, path)) = tally.panicked.first() {
        panic!(
            "fuzz {name}: {} of {} inputs panicked; the first, #{i}: {message} (input: {})",
            tally.panicked.len(),
            n + seeds.len(),
            path.display()
        );
    }
}

/// The shared data root when `RANKFORMER_DATA` names one (real files join the seeds).
fn data_root() -> Option<PathBuf> {
    let root = PathBuf::from(std::env::var_os("RANKFORMER_DATA")?);
    assert!(
        root.is_dir(),
        "RANKFORMER_DATA={} is not a directory",
        root.display()
    );
    Some(root)
}

/// The first `lines` lines of a file under the data root.
fn real_slice(root: &Path, rel: &str, lines: usize) -> Vec<u8> {
    let path = root.join(rel);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("RANKFORMER_DATA is set but {}: {e}", path.display()));
    let mut out: String = text.lines().take(lines).collect::<Vec<_>>().join("\n");
    out.push('\n');
    out.into_bytes()
}

/// A seeded pedestrian file in the ETH/UCY layout: `walkers` agents on straight lines with
/// a little curvature, frames 10 apart, some entering and leaving.
fn pedestrian_text(seed: u64, walkers: usize, frames: usize) -> Vec<u8> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rows = Vec::new();
    for a in 0..walkers {
        let (x0, y0): (f64, f64) = (rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0));
        let (vx, vy): (f64, f64) = (rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6));
        let enter = rng.random_range(0..frames / 3);
        let leave = rng.random_range(2 * frames / 3..frames + 1);
        for t in enter..leave {
            let (x, y) = (
                x0 + vx * t as f64,
                y0 + vy * t as f64 + 0.002 * (t * t) as f64,
            );
            rows.push((t * 10, a + 1, x, y));
        }
    }
    rows.sort_by_key(|r| (r.0, r.1));
    rows.iter()
        .map(|(f, a, x, y)| format!("{f}.0\t{a}.0\t{x:.4}\t{y:.4}\n"))
        .collect::<String>()
        .into_bytes()
}

/// A model small enough to run on every accepted input (8 observed, 12 predicted frames).
fn tiny_model() -> (RunConfig, RankFormer, ParamStore<f32>) {
    let mut c = RunConfig::from_toml("").unwrap();
    c.model = ModelConfig {
        d_model: 8,
        heads: 2,
        ffn: 16,
        bias_hidden: 8,
        k: 3,
        neighbours: 2,
        enc_layers: 1,
        dec_layers: 1,
        ..ModelConfig::default()
    };
    let mut store = ParamStore::new();
    let model = RankFormer::new(&mut store, &c.model, &mut ChaCha8Rng::seed_from_u64(1));
    (c, model, store)
}

/// What every accepted recording goes through: windows, scenes and a forward pass over the
/// first few windows; every predicted coordinate must be finite.
fn run_recording(rec: &Recording, model: &(RunConfig, RankFormer, ParamStore<f32>)) {
    let windows = windows_of(rec, &WindowConfig::default());
    let scene = SceneConfig {
        obs: 8,
        dt: 0.4,
        ..SceneConfig::default()
    };
    let few = &windows[..windows.len().min(3)];
    let preds = predict_windows(&model.1, &model.2, few, &scene, 2, Decode::Targets);
    for p in &preds {
        for a in &p.agents {
            assert!(
                a.modes.iter().flatten().flatten().all(|v| v.is_finite()),
                "a non-finite prediction from accepted data"
            );
        }
    }
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("fuzz-{name}"));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn eth_ucy_text_never_panics() {
    let mut seeds = vec![
        pedestrian_text(1, 6, 40),
        pedestrian_text(2, 3, 25),
        b"780\t1.0\t8.46\t3.59\n790\t1.0\t8.50\t3.60\n".to_vec(),
    ];
    if let Some(root) = data_root() {
        seeds.push(real_slice(
            &root,
            "eth_ucy/zara1/train/biwi_hotel_train.txt",
            400,
        ));
        seeds.push(real_slice(&root, "eth_ucy/eth/test/biwi_eth.txt", 400));
    }
    let model = tiny_model();
    let dir = scratch("eth");
    campaign("eth_ucy", &seeds, cases(4000), |bytes| {
        let path = Path::new("fuzz.txt");
        let parsed = match std::str::from_utf8(bytes) {
            Ok(text) => trajdata::eth_ucy::parse(path, text),
            // Not UTF-8: the file path, which must say so.
            Err(_) => {
                let file = dir.join("not-utf8.txt");
                std::fs::write(&file, bytes).unwrap();
                trajdata::eth_ucy::read_file(&file)
            }
        };
        match parsed {
            Ok(rec) => {
                run_recording(&rec, &model);
                true
            }
            Err(_) => false,
        }
    });
}

#[test]
fn csv_and_ute_files_never_panic() {
    let ped = pedestrian_text(3, 5, 30);
    let comma: Vec<u8> = std::iter::once(b"frame,agent,x,y\n".to_vec())
        .chain(
            String::from_utf8_lossy(&ped)
                .lines()
                .map(|l| format!("{}\n", l.replace('\t', ",")).into_bytes()),
        )
        .flatten()
        .collect();
    let sim = trajdata::simulator::simulate(&trajdata::simulator::MergeConfig {
        duration: 40.0,
        ..Default::default()
    });
    let ute = trajdata::simulator::to_ute_csv(&sim);
    let ute: Vec<u8> = ute
        .lines()
        .take(300)
        .flat_map(|l| format!("{l}\n").into_bytes())
        .collect();
    let mut seeds = vec![ped, comma, ute];
    if let Some(root) = data_root() {
        for f in [
            "ute/format_fixture/test1.csv",
            "ute/format_fixture/test2.csv",
        ] {
            seeds.push(real_slice(&root, f, 300));
        }
    }
    let model = tiny_model();
    let dir = scratch("csv");
    let file = dir.join("input.csv");
    let header = CsvConfig {
        delimiter: b',',
        has_header: true,
        frame: Column::Name("frame".into()),
        agent: Column::Name("agent".into()),
        x: Column::Name("x".into()),
        y: Column::Name("y".into()),
        scale: 1.0,
        time_step: None,
    };
    campaign("csv_ute", &seeds, cases(800), |bytes| {
        std::fs::write(&file, bytes).unwrap();
        let mut accepted = false;
        for rec in [
            read_csv(&file, &CsvConfig::frame_agent_x_y_tsv()),
            read_csv(&file, &header),
            read_ute(&file, &UteColumns::default(), 0.5),
            read_ute_pixels(&file, 0.1),
        ]
        .into_iter()
        .flatten()
        {
            run_recording(&rec, &model);
            accepted = true;
        }
        accepted
    });
}

#[test]
fn config_toml_never_panics() {
    let seeds: Vec<Vec<u8>> = [
        RunConfig::from_toml("").unwrap().to_toml(),
        include_str!("../scripts/eth_ucy.toml").to_string(),
        include_str!("../scripts/paper.toml").to_string(),
        include_str!("../scripts/mlp.toml").to_string(),
        include_str!("../scripts/vehicles.toml").to_string(),
    ]
    .into_iter()
    .map(String::into_bytes)
    .collect();
    campaign("config", &seeds, cases(1500), |bytes| {
        let Ok(text) = std::str::from_utf8(bytes) else {
            return false;
        };
        let Ok(c) = RunConfig::from_toml(text) else {
            return false;
        };
        if c.model.validate().is_err() || c.train.validate().is_err() {
            return false;
        }
        // A model small enough to build in a moment is built.
        let m = &c.model;
        if m.d_model <= 128 && m.ffn <= 512 && m.k <= 32 && m.enc_layers + m.dec_layers <= 8 {
            let mut store = ParamStore::<f32>::new();
            RankFormer::new(&mut store, m, &mut ChaCha8Rng::seed_from_u64(0));
        }
        true
    });
}

#[test]
fn checkpoints_never_panic() {
    let dir = scratch("ckpt");
    let (config, _, store) = tiny_model();
    let good = dir.join("good.safetensors");
    save_weights(&good, &store, &config, &[]).unwrap();
    let seed = std::fs::read(&good).unwrap();
    let header = 8 + u64::from_le_bytes(seed[..8].try_into().unwrap()) as usize;
    let windows = windows_of(
        &trajdata::eth_ucy::parse(
            Path::new("w.txt"),
            std::str::from_utf8(&pedestrian_text(4, 4, 30)).unwrap(),
        )
        .unwrap(),
        &WindowConfig::default(),
    );
    assert!(!windows.is_empty());
    let file = dir.join("input.safetensors");
    // Most mutations land in the header (JSON and the config), some in the tensor bytes. A
    // mutated config can describe a model near the parameter cap, which is built (seconds)
    // before its weights are found missing: this campaign is the slow one.
    let mut m = Mutator::new(fuzz_seed() ^ 77);
    let head = seed[..header].to_vec();
    campaign(
        "checkpoint",
        std::slice::from_ref(&seed),
        cases(300),
        |bytes| {
            let bytes = if m.below(4) == 0 {
                bytes.to_vec()
            } else {
                let mut h = m.mutate(&head, &head);
                h.extend_from_slice(&seed[header.min(seed.len())..]);
                h
            };
            std::fs::write(&file, &bytes).unwrap();
            match load_model(&file) {
                Ok(loaded) => {
                    let scene = SceneConfig {
                        obs: loaded.config.model.obs,
                        dt: 0.4,
                        ..SceneConfig::default()
                    };
                    if loaded.config.model.obs == 8 && loaded.config.model.pred == 12 {
                        predict_windows(
                            &loaded.model,
                            &loaded.store,
                            &windows[..1],
                            &scene,
                            1,
                            Decode::Targets,
                        );
                    }
                    true
                }
                Err(_) => false,
            }
        },
    );
}

#[test]
fn plain_tracks_never_panic() {
    let (config, model, store) = tiny_model();
    let predictor = Predictor::new(model, store, &config);
    let seeds = vec![pedestrian_text(5, 4, 8), pedestrian_text(6, 8, 12)];
    campaign("tracks", &seeds, cases(1500), |bytes| {
        // Rows of whatever numbers the text holds: frame, agent, x, y.
        let text = String::from_utf8_lossy(bytes);
        let rows: Vec<Observation> = text
            .lines()
            .filter_map(|l| {
                let v: Vec<f64> = l
                    .split(['\t', ',', ' '])
                    .filter_map(|f| f.parse().ok())
                    .collect();
                (v.len() >= 4).then(|| Observation {
                    frame: v[0] as i64,
                    agent: v[1] as i64,
                    x: v[2],
                    y: v[3],
                })
            })
            .collect();
        match predictor.predict(&rows) {
            Ok(forecasts) => {
                let text = format!("{forecasts:?}");
                assert!(!text.contains("NaN") && !text.contains("inf"), "{text}");
                true
            }
            Err(_) => false,
        }
    });
}
