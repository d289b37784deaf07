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
