//! The binary's share of the standing fuzz campaign (the library's is `tests/fuzz_inputs.rs`):
//! mutated predictions files (CSV and JSON) for `rankformer plot`, and mutated `--window`
//! and `--layer` arguments for `rankformer explain`. Every run must end with exit status 0
//! or 2 (a clear error), never a panic (101) or a signal. Scaled by `RANKFORMER_FUZZ_SCALE`
//! like the library's campaign.

mod common;

#[path = "../../../tests/common/mutator.rs"]
mod mutator;

use common::{bin, ok, scratch, trained_on_hand};
use mutator::Mutator;

use std::path::Path;
use std::process::Command;

fn scale() -> usize {
    std::env::var("RANKFORMER_FUZZ_SCALE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1)
}

/// Runs `cmd`; fails unless it exited with 0 or 2, naming `what` was fed to it.
fn ends_cleanly(cmd: &mut Command, what: &str) -> bool {
    let out = cmd.output().unwrap();
    let code = out.status.code();
    assert!(
        matches!(code, Some(0 | 2)),
        "{what}: exit {code:?}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    code == Some(0)
}

#[test]
fn plot_and_explain_inputs_never_crash_the_binary() {
    let dir = scratch("fuzzcli");
    let run = trained_on_hand(&dir, &[]);
    let data = dir.join("data");
    let mut seeds = Vec::new();
    for ext in ["csv", "json"] {
        let file = dir.join(format!("p.{ext}"));
        ok(bin()
            .arg("predict")
            .arg("--run")
            .arg(&run)
            .arg("--out")
            .arg(&file));
        seeds.push((ext, std::fs::read(&file).unwrap()));
    }
    let mut m = Mutator::new(0xF122);
    let (mut accepted, mut total) = (0, 0);
    let svg = dir.join("grid.svg");
    for i in 0..150 * scale() {
        let (ext, seed) = &seeds[i % 2];
        let input = m.mutate(seed, seed);
        let file = dir.join(format!("mutated.{ext}"));
        std::fs::write(&file, &input).unwrap();
        let mut cmd = bin();
        cmd.args(["plot", "--windows", "4", "--split", "hand", "--data"])
            .arg(&data)
            .arg("--predictions")
            .arg(&file)
            .arg("--out")
            .arg(&svg);
        let what = format!(
            "plot of mutated {ext} #{i}: {}",
            String::from_utf8_lossy(&input)
        );
        accepted += usize::from(ends_cleanly(&mut cmd, &what));
        total += 1;
    }
    let args: [&[u8]; 6] = [
        b"0",
        b"3",
        b"hand.txt:40",
        b"encoder:0",
        b"ranker",
        b"encoder:1",
    ];
    for i in 0..100 * scale() {
        let (w0, w1, l0, l1) = (m.below(3), m.below(3), 3 + m.below(3), 3 + m.below(3));
        let window = m.mutate(args[w0], args[w1]);
        let layer = m.mutate(args[l0], args[l1]);
        let (window, layer) = (
            String::from_utf8_lossy(&window).into_owned(),
            String::from_utf8_lossy(&layer).into_owned(),
        );
        // An argument cannot hold a NUL byte, nor pass Linux's 128 KiB for one string.
        if window.contains('\0') || layer.contains('\0') || window.len() + layer.len() > 4096 {
            continue;
        }
        let mut cmd = bin();
        cmd.args(["explain", "--window", &window, "--layer", &layer, "--run"])
            .arg(&run)
            .arg("--out")
            .arg(dir.join("x.svg"));
        let what = format!("explain --window {window:?} --layer {layer:?} (#{i})");
        accepted += usize::from(ends_cleanly(&mut cmd, &what));
        total += 1;
    }
    eprintln!(
        "fuzz cli: {total} runs of the binary, {accepted} accepted, the rest refused with exit 2"
    );
    assert!(Path::new(&run).exists());
    let _ = std::fs::remove_dir_all(&dir);
}
