//! Helpers the CLI's integration tests share: the binary, scratch folders, the tiny config
//! and the simulator's data flags.
#![allow(dead_code)] // each test file uses a different subset

use std::path::{Path, PathBuf};
use std::process::Command;

/// The `rankformer` binary, with `RANKFORMER_DATA` removed so nothing is found by accident.
pub fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rankformer"));
    c.env_remove("RANKFORMER_DATA");
    c
}

/// A fresh, empty folder under the temp dir, unique to this test process and tag.
pub fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("rankformer-test-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A model small enough to train in seconds: the `[model]` table.
pub const TINY_MODEL: &str = r#"
[model]
d_model = 32
heads = 2
ffn = 64
enc_layers = 1
dec_layers = 1
k = 3
bias_hidden = 8
"#;

/// The `[train]` table of [`train_tiny`]'s runs.
pub const TINY_TRAIN: &str = r#"
[train]
seed = 3
epochs = 2
batch_scenes = 4
warmup_steps = 5
"#;

/// The simulator's data flags.
pub const SIM: [&str; 4] = ["--dataset", "synthetic", "--sim-minutes", "4"];

/// Every tensor of a safetensors file as raw f32 bits, by name (bit-for-bit comparisons).
pub fn weight_bits(path: &Path) -> std::collections::BTreeMap<String, Vec<u32>> {
    nn::weights::read_tensors(path)
        .unwrap()
        .tensors
        .into_iter()
        .map(|(n, t)| (n, t.data().iter().map(|v| v.to_bits()).collect()))
        .collect()
}

/// Runs `cmd`, asserts success, returns its standard output.
pub fn ok(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Trains the tiny model ([`TINY_MODEL`], [`TINY_TRAIN`]; plus `extra` flags) on the
/// simulator into `<dir>/<name>`; returns the run.
pub fn train_tiny(dir: &Path, name: &str, extra: &[&str]) -> PathBuf {
    let config = dir.join("tiny.toml");
    std::fs::write(&config, format!("{TINY_MODEL}{TINY_TRAIN}")).unwrap();
    let run = dir.join(name);
    ok(bin()
        .arg("train")
        .args(SIM)
        .arg("--quiet")
        .arg("--config")
        .arg(&config)
        .args(extra)
        .arg("--out")
        .arg(&run));
    run
}

/// Two walkers for 25 frames (10 apart) and a third for the first 5, as
/// `<root>/hand/{train,val,test}/hand.txt`; returns the file's text.
pub fn hand_scene(root: &Path) -> String {
    let mut text = String::new();
    for f in 0..25 {
        let t = f as f64;
        text.push_str(&format!("{}\t1\t{}\t0.0\n", f * 10, 0.5 * t));
        text.push_str(&format!("{}\t2\t{}\t1.0\n", f * 10, 12.0 - 0.45 * t));
        if f < 5 {
            text.push_str(&format!("{}\t3\t3.0\t{}\n", f * 10, -2.0 + 0.3 * t));
        }
    }
    for part in ["train", "val", "test"] {
        let dir = root.join("hand").join(part);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("hand.txt"), &text).unwrap();
    }
    text
}

/// The config of [`trained_on_hand`]: a model small enough for one epoch in a second.
pub const TINY_HAND: &str = r#"
[model]
d_model = 16
heads = 2
ffn = 32
enc_layers = 1
dec_layers = 1
k = 2
bias_hidden = 8

[train]
epochs = 1
batch_scenes = 2
warmup_steps = 1
"#;

/// Writes [`hand_scene`] under `<dir>/data` and trains [`TINY_HAND`] on it (plus `extra`
/// flags) into `<dir>/run`; returns the run directory.
pub fn trained_on_hand(dir: &Path, extra: &[&str]) -> PathBuf {
    hand_scene(&dir.join("data"));
    let config = dir.join("tiny.toml");
    std::fs::write(&config, TINY_HAND).unwrap();
    let out = dir.join("run");
    ok(bin()
        .args(["train", "--quiet", "--split", "hand", "--data"])
        .arg(dir.join("data"))
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(&out)
        .args(extra));
    out
}
