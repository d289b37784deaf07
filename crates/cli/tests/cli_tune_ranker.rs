//! `rankformer tune-ranker` end to end on the simulator: only `ranker.*` weights may change,
//! the kept epoch is the best on validation (the run's own, epoch 0, included), training
//! lowers `L_prob`, and bad input is one clear error.

mod common;

use common::{bin, ok, scratch, train_tiny, weight_bits};

use std::path::Path;

/// The tuning table: per epoch `(prob_loss, val_top1_ade)`.
fn table(path: &Path) -> Vec<(Option<f64>, f64)> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "epoch,prob_loss,val_top1_ade,val_top1_fde,val_min_ade,val_min_fde,val_hit_rate,\
         val_ranker_nll,val_top1_mode_share,seconds"
    );
    lines
        .enumerate()
        .map(|(i, l)| {
            let c: Vec<&str> = l.split(',').collect();
            assert_eq!(c[0], i.to_string());
            (c[1].parse().ok(), c[2].parse().unwrap())
        })
        .collect()
}

#[test]
fn only_the_ranker_learns_and_the_best_epoch_on_validation_is_kept() {
    let dir = scratch("tune-ranker");
    let run = train_tiny(&dir, "run", &[]);
    let out = dir.join("tuned.safetensors");
    let printed = ok(bin()
        .args(["tune-ranker", "--epochs", "3", "--lr", "3e-3", "--run"])
        .arg(&run)
        .arg("--out")
        .arg(&out));
    assert!(
        printed.contains("best validation top-1 ADE at epoch"),
        "{printed}"
    );

    let before = weight_bits(&run.join("best.safetensors"));
    let after = weight_bits(&out);
    assert_eq!(
        before.keys().collect::<Vec<_>>(),
        after.keys().collect::<Vec<_>>()
    );
    for (name, values) in &before {
        if !name.starts_with("ranker.") {
            assert_eq!(
                values, &after[name],
                "`{name}` moved but is not the ranker's"
            );
        }
    }

    let epochs = table(&out.with_extension("csv"));
    assert_eq!(epochs.len(), 4);
    assert_eq!(epochs[0].0, None);
    let losses: Vec<f64> = epochs[1..].iter().map(|e| e.0.unwrap()).collect();
    assert!(
        losses[2] < losses[0],
        "L_prob did not fall over the epochs: {losses:?}"
    );
    let meta = nn::weights::read_metadata(&out).unwrap();
    let provenance: serde_json::Value = serde_json::from_str(&meta["ranker_tuned"]).unwrap();
    let best = provenance["best_epoch"].as_u64().unwrap() as usize;
    let best_ade = epochs.iter().map(|e| e.1).fold(f64::INFINITY, f64::min);
    assert_eq!(epochs[best].1, best_ade, "kept epoch {best} of {epochs:?}");
    let ranker_moved = before
        .iter()
        .any(|(name, values)| name.starts_with("ranker.") && values != &after[name]);
    assert_eq!(ranker_moved, best > 0, "best epoch {best}");

    // The tuned checkpoint is a normal one: eval reads it with the run's data.
    let table = ok(bin().arg("eval").arg("--checkpoint").arg(&out));
    assert!(table.contains("rankformer"), "{table}");
}

#[test]
fn bad_input_is_one_error_and_exit_two() {
    let dir = scratch("tune-ranker-bad");
    let missing = dir.join("no-such-run");
    let out = bin()
        .args(["tune-ranker", "--run"])
        .arg(&missing)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-such-run"), "{err}");

    let run = train_tiny(&dir, "run", &[]);
    let out = bin()
        .args(["tune-ranker", "--epochs", "0", "--run"])
        .arg(&run)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--epochs"), "{err}");
    assert!(!run.join("ranker_tuned.safetensors").exists());
}
