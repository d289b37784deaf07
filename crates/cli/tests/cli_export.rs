//! `rankformer export` and `--model`: an exported model is the run's weights in half
//! precision with no path of the training machine, and every command that takes
//! `--checkpoint` takes it by name from `$RANKFORMER_MODELS` (or by path).

mod common;

use common::{bin, ok, scratch, trained_on_hand};

/// The first row of `eval --format csv` after the header (the model's).
fn model_row(out: &str) -> String {
    out.lines().nth(1).expect("a model row").to_string()
}

#[test]
fn an_exported_model_is_named_by_model_and_scores_as_its_run_to_f16s_precision() {
    let dir = scratch("export");
    let run = trained_on_hand(&dir, &[]);
    let models = dir.join("models");
    std::fs::create_dir_all(&models).unwrap();
    let file = models.join("hand.safetensors");
    ok(bin()
        .args(["export", "--run"])
        .arg(&run)
        .arg("--out")
        .arg(&file)
        .args(["--note", "made by a test"]));

    // Weights: each within f16's rounding of the run's; the metadata keeps the config and the
    // note, and drops the data path.
    let exact = common::weight_bits(&run.join("best.safetensors"));
    let half = nn::weights::read_tensors(&file).unwrap();
    assert_eq!(
        half.tensors.keys().collect::<Vec<_>>(),
        exact.keys().collect::<Vec<_>>()
    );
    for (name, bits) in &exact {
        for (b, h) in bits.iter().zip(half.tensors[name].data()) {
            let v = f32::from_bits(*b);
            assert!(
                (v - h).abs() <= (v.abs() * 2f32.powi(-11)).max(2f32.powi(-25)),
                "{name}: {v} stored as {h}"
            );
        }
    }
    assert_eq!(half.metadata["rankformer.note"], "made by a test");
    let config = &half.metadata["rankformer.config"];
    assert!(config.contains("split = \"hand\""), "{config}");
    assert!(!config.contains(dir.to_str().unwrap()), "{config}");
    let f32_size = std::fs::metadata(run.join("best.safetensors"))
        .unwrap()
        .len();
    let f16_size = std::fs::metadata(&file).unwrap().len();
    assert!(
        f16_size < f32_size * 6 / 10,
        "{f16_size} against {f32_size}"
    );

    // By name from $RANKFORMER_MODELS, with --data filling in the split it was trained for;
    // by path; and the same figures as the run to the table's precision on this tiny model.
    let by_name = ok(bin()
        .env("RANKFORMER_MODELS", &models)
        .args(["eval", "--model", "hand", "--format", "csv", "--data"])
        .arg(dir.join("data")));
    let by_path = ok(bin()
        .args(["eval", "--format", "csv", "--model"])
        .arg(&file)
        .arg("--data")
        .arg(dir.join("data")));
    assert_eq!(model_row(&by_name), model_row(&by_path));
    let of_run = ok(bin().args(["eval", "--format", "csv", "--run"]).arg(&run));
    let cells =
        |row: String| -> Vec<f64> { row.split(',').skip(6).map(|c| c.parse().unwrap()).collect() };
    for (a, b) in cells(model_row(&by_name))
        .iter()
        .zip(cells(model_row(&of_run)))
    {
        assert!((a - b).abs() <= 2e-3, "{by_name} against {of_run}");
    }
    let preds = dir.join("p.csv");
    ok(bin()
        .env("RANKFORMER_MODELS", &models)
        .args(["predict", "--model", "hand", "--out"])
        .arg(&preds)
        .arg("--data")
        .arg(dir.join("data")));
    assert!(std::fs::read_to_string(&preds).unwrap().lines().count() > 1);
}

#[test]
fn an_unknown_model_name_lists_the_models_there_are() {
    let dir = scratch("export-unknown");
    std::fs::write(dir.join("alpha.safetensors"), b"").unwrap();
    for command in [
        &["eval"][..],
        &["predict", "--out", "p.csv"],
        &["explain", "--window", "0", "--out", "e.svg"],
    ] {
        let out = bin()
            .env("RANKFORMER_MODELS", &dir)
            .args(command)
            .args(["--model", "zeta"])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{command:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("no model `zeta`") && err.contains("alpha"),
            "{command:?}: {err}"
        );
    }
}
