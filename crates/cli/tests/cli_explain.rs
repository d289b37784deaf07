//! `rankformer explain` and `rankformer plot` on a scene built by hand, where the number of
//! impact arrows is known whatever the weights: normalised impacts of agent i sum to 1 over
//! the other agents present at that frame, so with two agents present each has one link of
//! impact exactly 1, and with three present and no threshold there are six links.

mod common;

use common::{bin, scratch, trained_on_hand};

use std::path::Path;
use std::process::Command;

fn run(cmd: &mut Command) -> (i32, String) {
    let out = cmd.output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn ok(cmd: &mut Command) {
    let (code, err) = run(cmd);
    assert_eq!(code, 0, "{cmd:?}: {err}");
}

/// ETH/UCY-format scene, 25 frames (ids 0, 10, ..., 240): agents 1 and 2 walk towards each
/// other throughout; agent 3 is there only in frames 0..=40 (the first five).
/// Arrow heads in an explain SVG (the only polygons in the arrow colour), after checking
/// that the file parses as SVG.
fn arrows(svg: &Path) -> usize {
    let text = std::fs::read_to_string(svg).unwrap();
    let doc = roxmltree::Document::parse(&text).expect("the figure parses as XML");
    assert_eq!(doc.root_element().tag_name().name(), "svg");
    doc.descendants()
        .filter(|n| n.has_tag_name("polygon") && n.attribute("fill") == Some("#D62728"))
        .count()
}

fn explain(run: &Path, out: &Path, extra: &[&str]) -> (i32, String) {
    self::run(
        bin()
            .args(["explain", "--window", "0", "--run"])
            .arg(run)
            .arg("--out")
            .arg(out)
            .args(extra),
    )
}

#[test]
fn arrows_on_a_hand_built_scene_are_the_known_number() {
    let dir = scratch("arrows");
    let run = trained_on_hand(&dir, &[]);
    let svg = dir.join("scene.svg");
    let csv = dir.join("impacts.csv");

    // Last observed frame (frame id 70): agents 1 and 2 only, each the other's one link.
    let (code, err) = explain(&run, &svg, &["--impacts", csv.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(arrows(&svg), 2, "{err}");
    let links: Vec<(i64, i64, i64, f64)> = std::fs::read_to_string(&csv)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].parse().unwrap(),
                f[1].parse().unwrap(),
                f[2].parse().unwrap(),
                f[3].parse().unwrap(),
            )
        })
        .collect();
    let last: Vec<_> = links.iter().filter(|l| l.2 == 70).collect();
    assert_eq!(last.len(), 2);
    assert!(last.iter().all(|l| (l.3 - 1.0).abs() < 1e-6 && l.0 != l.1));
    // Every frame: per influenced agent, the kept links sum to at most 1, and never to self.
    for l in &links {
        assert_ne!(l.0, l.1, "self-impact is removed");
        let sum: f64 = links
            .iter()
            .filter(|m| m.0 == l.0 && m.2 == l.2)
            .map(|m| m.3)
            .sum();
        assert!(sum <= 1.0 + 1e-6, "agent {} at frame {}: {sum}", l.0, l.2);
    }
    // Agent 3 left after frame 40: no link to or from it at frame 50 or later.
    assert!(links.iter().all(|l| l.2 <= 40 || (l.0 != 3 && l.1 != 3)));

    // Frame 2 (id 20): three agents present; with no threshold, all six ordered pairs.
    let (code, err) = explain(&run, &svg, &["--frame", "2", "--threshold", "0"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(arrows(&svg), 6, "{err}");
    // Normalised impacts never exceed 1: a threshold above it leaves no arrow.
    let (code, err) = explain(&run, &svg, &["--threshold", "1.01"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(arrows(&svg), 0, "{err}");
    // The encoder's layer is there too.
    let (code, err) = explain(&run, &svg, &["--layer", "encoder:0"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(arrows(&svg), 2, "{err}");

    // Bad requests: one clear error each, exit 2.
    for (args, says) in [
        (&["--layer", "encoder:5"][..], "encoder layers"),
        (&["--layer", "decoder"][..], "ranker"),
        (&["--frame", "9"][..], "frames 0..7"),
        (&["--threshold", "-1"][..], "non-negative"),
    ] {
        let (code, err) = explain(&run, &svg, args);
        assert_eq!(code, 2, "{args:?}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
    let (code, err) = run_window(&run, &svg, "999");
    assert_eq!(code, 2);
    assert!(err.contains("windows"), "{err}");
    let (code, err) = run_window(&run, &svg, "hand.txt:30");
    assert_eq!(code, 0, "{err}");

    // Training curves from metrics.csv parse as SVG and carry the series.
    let curves = dir.join("curves.svg");
    ok(bin()
        .args(["plot", "--run"])
        .arg(&run)
        .arg("--out")
        .arg(&curves));
    let text = std::fs::read_to_string(&curves).unwrap();
    roxmltree::Document::parse(&text).expect("curves parse as XML");
    assert!(text.contains("L_traj") && text.contains("top-1 ADE"));
    let _ = std::fs::remove_dir_all(&dir);
}

fn run_window(run: &Path, out: &Path, spec: &str) -> (i32, String) {
    self::run(
        bin()
            .args(["explain", "--window", spec, "--run"])
            .arg(run)
            .arg("--out")
            .arg(out),
    )
}

#[test]
fn a_model_without_spatial_attention_has_nothing_to_explain() {
    let dir = scratch("nospatial");
    let run = trained_on_hand(&dir, &["--no-spatial"]);
    let (code, err) = explain(&run, &dir.join("x.svg"), &[]);
    assert_eq!(code, 2);
    assert!(err.contains("no spatial attention"), "{err}");
    assert!(!dir.join("x.svg").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_prediction_grid_draws_one_scene_per_window() {
    let dir = scratch("grid");
    let run = trained_on_hand(&dir, &[]);
    let preds = dir.join("p.csv");
    ok(bin()
        .arg("predict")
        .arg("--run")
        .arg(&run)
        .arg("--out")
        .arg(&preds));
    let grid = dir.join("grid.svg");
    ok(bin()
        .args([
            "plot",
            "--windows",
            "4",
            "--cols",
            "2",
            "--split",
            "hand",
            "--data",
        ])
        .arg(dir.join("data"))
        .arg("--predictions")
        .arg(&preds)
        .arg("--out")
        .arg(&grid));
    let text = std::fs::read_to_string(&grid).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap();
    let captions = doc
        .descendants()
        .filter(|n| {
            n.has_tag_name("text") && n.text().is_some_and(|t| t.contains("hand.txt from frame"))
        })
        .count();
    assert_eq!(captions, 4);
    // Blue dots: the two agents present at the last observed frame of each of the 4 scenes.
    let dots = doc
        .descendants()
        .filter(|n| n.has_tag_name("circle") && n.attribute("fill") == Some("#0000FF"))
        .count();
    assert_eq!(dots, 8);

    // A prediction file with a NaN point or a negative mode index is refused, naming it.
    let text = std::fs::read_to_string(&preds).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let good = lines[1].clone();
    let mut fields: Vec<&str> = good.split(',').collect();
    let last = fields.len() - 1;
    fields[last] = "NaN";
    lines[1] = fields.join(",");
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, lines.join("\n")).unwrap();
    let plot_bad = |file: &Path| {
        self::run(
            bin()
                .args(["plot", "--windows", "4", "--split", "hand", "--data"])
                .arg(dir.join("data"))
                .arg("--predictions")
                .arg(file)
                .arg("--out")
                .arg(dir.join("bad.svg")),
        )
    };
    let (code, err) = plot_bad(&bad);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("is not a finite coordinate"), "{err}");
    let mut fields: Vec<&str> = good.split(',').collect();
    fields[3] = "-1";
    lines[1] = fields.join(",");
    std::fs::write(&bad, lines.join("\n")).unwrap();
    let (code, err) = plot_bad(&bad);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("mode `-1` is not a mode index"), "{err}");
    assert!(!dir.join("bad.svg").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
