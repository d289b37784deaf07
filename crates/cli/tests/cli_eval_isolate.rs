//! `rankformer eval --isolate`: every target evaluated alone. A `--no-spatial` model never
//! looks at other agents, so its numbers must not move when they are removed (a check that
//! the ablation leaks nothing between agents); a model with spatial attention reads its
//! neighbours, so its numbers must move. The baselines never use neighbours.

mod common;

use common::{SIM, bin, ok, scratch, train_tiny};

/// `eval --format json` of a run, normal or isolated.
fn eval(run: &std::path::Path, isolate: bool) -> serde_json::Value {
    let mut cmd = bin();
    cmd.arg("eval")
        .arg("--run")
        .arg(run)
        .args(["--format", "json"]);
    if isolate {
        cmd.arg("--isolate");
    }
    serde_json::from_str(&ok(&mut cmd)).unwrap()
}

fn metric(v: &serde_json::Value, name: &str) -> f64 {
    v[name].as_f64().unwrap_or_else(|| panic!("{name} in {v}"))
}

#[test]
fn isolating_targets_changes_nothing_without_spatial_attention_and_something_with_it() {
    let dir = scratch("isolate");
    let plain = train_tiny(&dir, "nospatial", &["--no-spatial"]);
    let spatial = train_tiny(&dir, "spatial", &[]);

    let (a, b) = (eval(&plain, false), eval(&plain, true));
    assert_eq!(b["isolated"], true);
    assert_eq!(a["targets"], b["targets"], "the same targets are scored");
    assert!(
        metric(&b, "windows") > metric(&a, "windows"),
        "one window per target"
    );
    for name in ["top1_ade", "top1_fde", "min_ade", "min_fde"] {
        let (x, y) = (metric(&a, name), metric(&b, name));
        assert!(
            (x - y).abs() <= 1e-5 * x.abs().max(1.0),
            "{name}: {x} vs {y} without spatial attention"
        );
    }
    // Baselines are per agent: identical.
    for (x, y) in a["baselines"]
        .as_array()
        .unwrap()
        .iter()
        .zip(b["baselines"].as_array().unwrap())
    {
        assert_eq!(x["top1_ade"], y["top1_ade"]);
    }

    let (c, d) = (eval(&spatial, false), eval(&spatial, true));
    let (x, y) = (metric(&c, "top1_ade"), metric(&d, "top1_ade"));
    assert!(
        (x - y).abs() > 1e-4,
        "spatial attention reads the neighbours: {x} vs {y}"
    );
}

#[test]
fn the_table_says_targets_were_evaluated_alone() {
    let out = ok(bin()
        .arg("eval")
        .args(SIM)
        .args(["--baseline", "cv", "--isolate"]));
    assert!(out.contains("each target alone"), "{out}");
}
