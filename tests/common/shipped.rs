//! The shipped models in `models/` and the figures `models/figures.csv` states for them:
//! shared by `tests/shipped_models.rs` (the simulator's model, always) and
//! `tests/real_data.rs` (an ETH/UCY model, with the data), which include this file by path.

use std::collections::BTreeMap;
use std::path::PathBuf;

use trajdata::metrics::Metrics;
use trajdata::spec::DataSpec;

/// The repository's `models/` folder.
pub fn models_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/models"))
}

/// The `shipped` rows of `models/figures.csv` for `name`, by part (`test`, `val`), as
/// column name → value.
pub fn stated_figures(name: &str) -> BTreeMap<String, BTreeMap<String, String>> {
    let text =
        std::fs::read_to_string(models_dir().join("figures.csv")).expect("models/figures.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|cells| cells[0] == name && cells[2] == "shipped")
        .map(|cells| {
            let row = header
                .iter()
                .zip(&cells)
                .map(|(h, c)| (h.to_string(), c.to_string()))
                .collect();
            (cells[1].to_string(), row)
        })
        .collect()
}

/// Evaluates the shipped model `name` on `part` of the data it was trained for, with the
/// data root of `data` when given (ETH/UCY), as `rankformer eval --model <name>` does.
pub fn evaluate_shipped(
    name: &str,
    part: trajdata::eth_ucy::Part,
    data: Option<PathBuf>,
) -> Metrics {
    let path = rankformer::shipped::resolve_in(name, &models_dir()).expect("a shipped model");
    let loaded = rankformer::train::checkpoint::load_model(&path).expect("the model loads");
    let mut spec: DataSpec = loaded
        .config
        .data
        .clone()
        .try_into()
        .expect("its [data] table");
    assert!(
        spec.data.is_none(),
        "{name}: a shipped model names no path of the machine it trained on"
    );
    spec.data = data;
    let windows = spec.windows(part).expect("the data");
    rankformer::predict::evaluate(
        &loaded.model,
        &loaded.store,
        &windows,
        &spec.scene_config().expect("a scene config"),
        loaded.config.train.eval_batch_scenes,
    )
}

/// Asserts that `metrics` are the figures `models/figures.csv` states (to its four decimals).
pub fn assert_stated(name: &str, part: &str, metrics: &Metrics) {
    let stated = &stated_figures(name)[part];
    let measured = [
        ("top1_ade", metrics.top1_ade),
        ("top1_fde", metrics.top1_fde),
        ("min_ade", metrics.min_ade),
        ("min_fde", metrics.min_fde),
        ("top1_hit_rate", metrics.top1_hit_rate),
    ];
    for (column, value) in measured {
        let want: f64 = stated[column].parse().expect("a number");
        assert!(
            (value - want).abs() <= 5.1e-5,
            "{name} {part} {column}: measured {value:.6}, models/figures.csv says {want}"
        );
    }
    assert_eq!(
        stated["targets"],
        metrics.targets.to_string(),
        "{name} {part} targets"
    );
}
