//! `docs/results.json`: the figures of the results document as a list of records, one per
//! run and part, with the metric names of `rankformer eval --format json`.

use std::path::Path;

use super::Group;

/// What a variant name of `scripts/reproduce.sh` trains: `full`, `no-spatial`, `paper` (the
/// paper's model, `scripts/paper.toml`) or `mlp` (the own-states baseline).
fn model_of(variant: &str) -> &'static str {
    if variant.starts_with("paper") {
        "paper"
    } else if variant.starts_with("mlp") {
        "mlp"
    } else if variant.contains("nospatial") {
        "no-spatial"
    } else {
        "full"
    }
}

/// Writes the records of every run of `groups` to `path` (atomically): `split` (the group),
/// `variant`, `model`, `k`, `seed`, `part` (`test` or `val`) and every field of the metrics.
pub(super) fn write(path: &Path, groups: &[(&str, Group)]) -> Result<(), String> {
    let mut records = Vec::new();
    for (split, g) in groups {
        for (variant, r) in &g.runs {
            let mut parts = vec![(r.part, &r.metrics)];
            if r.part != "val"
                && let Some(v) = &r.val
            {
                parts.push(("val", v));
            }
            for (part, m) in parts {
                let mut rec = serde_json::json!({
                    "split": split,
                    "variant": variant,
                    "model": model_of(variant),
                    "seed": r.seed,
                    "part": part,
                });
                let fields = serde_json::to_value(m).expect("metrics serialise");
                if let (Some(rec), Some(fields)) = (rec.as_object_mut(), fields.as_object()) {
                    rec.extend(fields.iter().map(|(k, v)| (k.clone(), v.clone())));
                }
                records.push(rec);
            }
        }
    }
    let text = serde_json::to_string_pretty(&records).expect("records serialise") + "\n";
    nn::fs::atomic_write(path, text.as_bytes()).map_err(|e| format!("{}: {e}", path.display()))
}
