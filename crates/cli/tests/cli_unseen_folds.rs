//! `scripts/unseen_folds.sh` on a small data root in the Social-GAN layout (every scene a few
//! walkers): it trains one run per seed and fold, scores each on the held-out site exactly
//! as `rankformer eval` does, prints one line a run and the seed's mean, keeps a scored run
//! when started again, and refuses a bad seed.

mod common;

use common::{bin, ok, scratch};

use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "../../../tests/common/sgan_layout.rs"]
mod sgan_layout;

use sgan_layout::write_layout;

/// Four walkers over 30 frames (frame step 10), their speed set by the scene's place in
/// [`SCENES`] so that the sites differ.
fn walkers(scene: usize) -> String {
    let mut text = String::new();
    for f in 0..30 {
        let t = f as f64;
        for a in 0..4 {
            let y = a as f64;
            let v = 0.3 + 0.02 * scene as f64;
            let x = if a % 2 == 0 { v * t } else { 12.0 - v * t };
            text.push_str(&format!(
                "{}\t{}\t{x}\t{}\n",
                f * 10,
                a + 1,
                y + 0.01 * t * y
            ));
        }
    }
    text
}

/// A data root with the Social-GAN split layout, every scene its own walkers.
fn data_root(dir: &Path) -> PathBuf {
    write_layout(dir, &walkers);
    dir.to_path_buf()
}

fn script(data: &Path, runs: &Path, config: &Path, seeds: &[&str]) -> Command {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut c = Command::new("bash");
    c.arg(root.join("scripts/unseen_folds.sh"))
        .arg(data)
        .arg(runs)
        .arg(config)
        .arg("t")
        .args(seeds)
        .env("RANKFORMER", env!("CARGO_BIN_EXE_rankformer"))
        .env("EPOCHS", "1")
        .env("K", "2")
        .env("JOBS", "2")
        .env("FOLDS", "hotel.eth")
        .env_remove("RANKFORMER_DATA");
    c
}

/// The model's minADE/minFDE in an `eval --format json` record.
fn min_figures(json: &str) -> (f64, f64) {
    let v: serde_json::Value = serde_json::from_str(json).unwrap();
    (
        v["min_ade"].as_f64().unwrap(),
        v["min_fde"].as_f64().unwrap(),
    )
}

#[test]
fn each_seed_is_trained_scored_on_the_unseen_site_and_kept() {
    let dir = scratch("unseen-folds");
    let data = data_root(&dir.join("data"));
    let runs = dir.join("runs");
    let config = dir.join("tiny.toml");
    std::fs::write(
        &config,
        "[model]\nd_model = 16\nheads = 2\nffn = 32\nenc_layers = 1\ndec_layers = 1\n\
         bias_hidden = 8\n\n[train]\nbatch_scenes = 4\nwarmup_steps = 2\n",
    )
    .unwrap();
    let printed = ok(&mut script(&data, &runs, &config, &["0", "1"]));
    let lines: Vec<Vec<&str>> = printed.lines().map(|l| l.split('\t').collect()).collect();
    assert_eq!(lines.len(), 5, "{printed}");
    assert_eq!(lines[0], ["run", "min_ade", "min_fde"]);
    for (seed, at) in [(0, 1), (1, 3)] {
        let run = runs.join(format!("t-s{seed}-hotel.eth"));
        // The run's line is what eval prints for it on the fold's test part (the eth site).
        let eval = ok(bin()
            .env("RAYON_NUM_THREADS", "1")
            .args(["eval", "--run"])
            .arg(&run)
            .arg("--data")
            .arg(runs.join("folds"))
            .args(["--split", "hotel.eth", "--format", "json"]));
        let (ade, fde) = min_figures(&eval);
        assert_eq!(
            min_figures(&std::fs::read_to_string(run.join("unseen.json")).unwrap()),
            (ade, fde)
        );
        let name = format!("t-s{seed}-hotel.eth");
        let want = [name.as_str(), &format!("{ade:.4}"), &format!("{fde:.4}")];
        assert_eq!(lines[at], want, "{printed}");
        // One fold: the seed's mean is that fold's figure.
        let mean = format!("t-s{seed}-mean");
        assert_eq!(
            lines[at + 1],
            [mean.as_str(), want[1], want[2]],
            "{printed}"
        );
        assert!(ade > 0.0 && fde > 0.0, "{printed}");
    }
    // Seeds give different runs.
    assert_ne!(lines[1][1..], lines[3][1..], "{printed}");
    // Started again, the scored runs are kept: nothing trains, the same lines are printed.
    let log = runs.join("t-s0-hotel.eth.log");
    let before = std::fs::metadata(&log).unwrap().modified().unwrap();
    let out = script(&data, &runs, &config, &["0", "1"]).output().unwrap();
    assert!(out.status.success());
    assert_eq!(String::from_utf8(out.stdout).unwrap(), printed);
    assert!(String::from_utf8(out.stderr).unwrap().is_empty());
    assert_eq!(std::fs::metadata(&log).unwrap().modified().unwrap(), before);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_seed_that_is_not_a_number_is_refused() {
    let dir = scratch("unseen-folds-bad");
    let config = dir.join("c.toml");
    std::fs::write(&config, "").unwrap();
    let out = script(&dir, &dir.join("runs"), &config, &["0", "x"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("seed 'x'"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
