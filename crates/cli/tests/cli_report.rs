//! `rankformer report` over a small tree of tiny runs: the pedestrian tables (with the
//! mean ± sd over seeds), the vehicle table and the training table, each figure matching
//! what `rankformer eval` prints for that run.

mod common;

use common::{bin, ok};

use std::path::{Path, PathBuf};

const TINY: &str = r#"
[model]
d_model = 16
heads = 2
ffn = 32
enc_layers = 1
dec_layers = 1
bias_hidden = 8

[train]
epochs = 2
batch_scenes = 4
warmup_steps = 2
"#;

/// A pedestrian-like scene in ETH/UCY format (frame step 10, four walkers).
fn walkers(root: &Path) {
    let mut text = String::new();
    for f in 0..40 {
        let t = f as f64;
        for a in 0..4 {
            let y = a as f64;
            let x = if a % 2 == 0 { 0.4 * t } else { 16.0 - 0.35 * t };
            text.push_str(&format!(
                "{}\t{}\t{x}\t{}\n",
                f * 10,
                a + 1,
                y + 0.02 * t * y
            ));
        }
    }
    for part in ["train", "val", "test"] {
        let dir = root.join("walk").join(part);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("walk.txt"), &text).unwrap();
    }
}

fn train(config: &Path, out: &Path, flags: &[&str]) {
    ok(bin()
        .args(["train", "--quiet", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .args(flags));
    let res: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("resources.json")).unwrap())
            .unwrap();
    assert!(res["steps"].as_u64().unwrap() > 0 && res["seconds"].as_f64().unwrap() > 0.0);
}

fn eval_json(run: &Path) -> serde_json::Value {
    serde_json::from_str(&ok(bin()
        .args(["eval", "--format", "json", "--run"])
        .arg(run)))
    .unwrap()
}

#[test]
fn report_tables_carry_each_runs_eval_figures() {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("rankformer-report-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    walkers(&dir.join("data"));
    let config = dir.join("tiny.toml");
    std::fs::write(&config, TINY).unwrap();
    let runs = dir.join("runs");
    let data = dir.join("data");
    let ped = ["--split", "walk", "--data", data.to_str().unwrap()];
    train(
        &config,
        &runs.join("zara1/k1-nospatial"),
        &[&ped[..], &["--k", "1", "--no-spatial"]].concat(),
    );
    for seed in ["0", "1"] {
        train(
            &config,
            &runs.join(format!("zara1/k6-seed{seed}")),
            &[&ped[..], &["--k", "3", "--seed", seed]].concat(),
        );
    }
    train(
        &config,
        &runs.join("zara1/k20"),
        &[&ped[..], &["--k", "4", "--select", "min-ade"]].concat(),
    );
    train(
        &config,
        &runs.join("zara1/k6-min"),
        &[&ped[..], &["--k", "3", "--select", "min-ade"]].concat(),
    );
    let mlp_config = dir.join("tiny_mlp.toml");
    std::fs::write(
        &mlp_config,
        TINY.replace("[model]\n", "[model]\narchitecture = \"own_mlp\"\n"),
    )
    .unwrap();
    train(
        &mlp_config,
        &runs.join("zara1/mlp-k1"),
        &[&ped[..], &["--k", "1"]].concat(),
    );
    let sim = ["--dataset", "synthetic", "--sim-minutes", "3"];
    train(
        &config,
        &runs.join("sim/k1-nospatial"),
        &[&sim[..], &["--k", "1", "--no-spatial"]].concat(),
    );
    train(
        &config,
        &runs.join("sim/k3"),
        &[&sim[..], &["--k", "3"]].concat(),
    );

    let md = dir.join("results.md");
    let notes = dir.join("tried.md");
    std::fs::write(&notes, "## What was tried\n\nA probe: 0.123/0.456.\n").unwrap();
    let json = dir.join("results.json");
    ok(bin()
        .args(["report", "--runs"])
        .arg(&runs)
        .arg("--out")
        .arg(&md)
        .arg("--json")
        .arg(&json)
        .arg("--notes")
        .arg(&notes));
    let doc = std::fs::read_to_string(&md).unwrap();

    let cell = |v: &serde_json::Value, a: &str, f: &str| {
        format!(
            "{:.2}/{:.2}",
            v[a].as_f64().unwrap(),
            v[f].as_f64().unwrap()
        )
    };
    let k1 = eval_json(&runs.join("zara1/k1-nospatial"));
    let s0 = eval_json(&runs.join("zara1/k6-seed0"));
    let s1 = eval_json(&runs.join("zara1/k6-seed1"));
    let row = doc
        .lines()
        .find(|l| l.starts_with("| zara1 |"))
        .expect("a zara1 row");
    assert!(row.contains(&cell(&k1, "top1_ade", "top1_fde")), "{row}");
    // The learned baseline beside them.
    let mlp = eval_json(&runs.join("zara1/mlp-k1"));
    assert!(row.contains(&cell(&mlp, "top1_ade", "top1_fde")), "{row}");
    // CV beside them is eval's CV on the same windows.
    let cv = &k1["baselines"][0];
    assert_eq!(cv["model"], "cv");
    assert!(row.contains(&cell(cv, "top1_ade", "top1_fde")), "{row}");
    // The full model: mean over the two seeds, n=2.
    let mean = |name: &str| (s0[name].as_f64().unwrap() + s1[name].as_f64().unwrap()) / 2.0;
    let full = format!("{:.2}/{:.2} ± ", mean("top1_ade"), mean("top1_fde"));
    assert!(
        row.contains(&full) && row.contains("(n=2)"),
        "{row}\nwanted {full}"
    );
    // Paper's claims copied beside ours.
    assert!(row.contains("0.26/0.55"), "{row}");
    assert!(doc.contains("| **average** |"));
    // The published single-prediction models beside the full model's seed-mean top-1.
    let published = doc
        .lines()
        .filter(|l| l.starts_with("| zara1 |"))
        .find(|l| l.contains("0.41/0.88"))
        .expect("a zara1 row of published K=1 models (LSTM 0.41/0.88)");
    let top1 = format!("{:.2}/{:.2} |", mean("top1_ade"), mean("top1_fde"));
    assert!(published.ends_with(&top1), "{published}\nwanted {top1}");

    // Table (c): the ranker's figures, the seeds' means of eval's.
    let ranker = format!(
        "| zara1 | {:.1}% | {:.1}% | {:.3} | {:.1}% |",
        100.0 * mean("top1_hit_rate"),
        100.0 * mean("best_fixed_hit_rate"),
        mean("ranker_nll"),
        100.0 * mean("top1_mode_share")
    );
    assert!(doc.contains(&ranker), "{doc}\nwanted {ranker}");
    assert!(doc.contains("(uniform: ln 3 = 1.099)"));
    // Table (c′): the K=20 run's ranker, one run, its own eval figures.
    let k20 = eval_json(&runs.join("zara1/k20"));
    let f = |name: &str| k20[name].as_f64().unwrap();
    let ranker20 = format!(
        "| zara1 | {:.1}% | {:.1}% | {:.3} | {:.1}% |",
        100.0 * f("top1_hit_rate"),
        100.0 * f("best_fixed_hit_rate"),
        f("ranker_nll"),
        100.0 * f("top1_mode_share")
    );
    let c20 = doc
        .split("### (c′) What the ranker knows (full model K=4, one run, test part)")
        .nth(1)
        .expect("table (c′)");
    assert!(c20.contains(&ranker20), "{c20}\nwanted {ranker20}");
    assert!(c20.contains("(uniform: ln 4 = 1.386)"));

    // Table (b): the best-of-6 model's min-over-K beside the seeds' column, and in the
    // averages' line below the table.
    let best = eval_json(&runs.join("zara1/k6-min"));
    let min_row = doc
        .split("min-over-K ADE/FDE")
        .nth(1)
        .and_then(|t| t.lines().find(|l| l.starts_with("| zara1 |")))
        .expect("a zara1 row of table (b)");
    let seeds_then_best = format!("(n=2) | {} |", cell(&best, "min_ade", "min_fde"));
    assert!(
        min_row.contains(&seeds_then_best),
        "{min_row}\nwanted {seeds_then_best}"
    );
    let c6 = doc
        .split("### (c″) What the ranker knows (best-of-6 model, the K=20 recipe at K=3, one run, test part)")
        .nth(1)
        .expect("table (c″)");
    let ranker_best = format!(
        "| zara1 | {:.1}% | {:.1}% | {:.3} | {:.1}% |",
        100.0 * best["top1_hit_rate"].as_f64().unwrap(),
        100.0 * best["best_fixed_hit_rate"].as_f64().unwrap(),
        best["ranker_nll"].as_f64().unwrap(),
        100.0 * best["top1_mode_share"].as_f64().unwrap()
    );
    assert!(c6.contains(&ranker_best), "{c6}\nwanted {ranker_best}");
    let best_avg = format!(
        "the best-of-6 model's {},",
        cell(&best, "min_ade", "min_fde")
    );
    assert!(doc.contains(&best_avg), "wanted {best_avg}");

    // Vehicle table: the K=3 run's top-1 and oracle rows.
    let k3 = eval_json(&runs.join("sim/k3"));
    let top1 = format!(
        "| ours | yes | 3 | top-1 | {:.2} | {:.2} |",
        k3["top1_ade"].as_f64().unwrap(),
        k3["top1_fde"].as_f64().unwrap()
    );
    let oracle = format!(
        "| ours | yes | 3 | oracle (min@K) | {:.2} | {:.2} |",
        k3["min_ade"].as_f64().unwrap(),
        k3["min_fde"].as_f64().unwrap()
    );
    assert!(doc.contains(&top1), "{doc}\nwanted {top1}");
    assert!(doc.contains(&oracle), "{doc}\nwanted {oracle}");
    assert!(doc.contains("| ours | no | 1 | single mode |"));
    // The lane-change line of the K=3 simulator run.
    assert!(
        doc.contains("`k3`: the top-1 mode changes lane for"),
        "{doc}"
    );
    // results.json: one record per run and part, with eval's metric names and values.
    let records: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let find = |variant: &str, part: &str| {
        records
            .iter()
            .find(|r| r["split"] == "zara1" && r["variant"] == variant && r["part"] == part)
            .unwrap_or_else(|| panic!("no record zara1/{variant}/{part}"))
    };
    let rec = find("k6-seed0", "test");
    assert_eq!(
        (rec["model"].as_str(), rec["k"].as_u64()),
        (Some("full"), Some(3))
    );
    assert_eq!(rec["top1_ade"], s0["top1_ade"]);
    assert_eq!(rec["min_fde"], s0["min_fde"]);
    assert_eq!(find("mlp-k1", "test")["model"], "mlp");
    assert_eq!(find("k1-nospatial", "val")["model"], "no-spatial");
    assert!(find("k6-seed1", "val")["top1_ade"].as_f64().unwrap() > 0.0);
    // Training table: one row per run.
    assert_eq!(
        doc.lines()
            .filter(|l| l.starts_with("| zara1 | k")
                || l.starts_with("| zara1 | mlp")
                || l.starts_with("| sim | k"))
            .count(),
        8
    );

    // The hand-written notes come last, verbatim, marked as not made by the command.
    let tail = doc
        .split("written by hand")
        .nth(1)
        .expect("the notes' marker");
    assert!(
        tail.contains("## What was tried\n\nA probe: 0.123/0.456."),
        "{tail}"
    );
    // Notes that cannot be read: an error naming the file, and no document written over.
    let out = bin()
        .args(["report", "--runs"])
        .arg(&runs)
        .arg("--out")
        .arg(dir.join("y.md"))
        .arg("--notes")
        .arg(dir.join("missing.md"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.md (--notes)"));
    assert!(!dir.join("y.md").exists());

    // Nothing to report is an error naming the folder.
    let out = bin()
        .args(["report", "--runs"])
        .arg(dir.join("data"))
        .arg("--out")
        .arg(dir.join("x.md"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no finished run"));
    let _ = std::fs::remove_dir_all(&dir);
}
