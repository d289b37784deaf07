//! The CLI's dataset commands on small files this test writes itself.

mod common;

use common::bin;

use std::path::{Path, PathBuf};
use std::process::Command;

/// A split `toy` whose test part holds `text` in `scene.txt`.
fn toy_root(tag: &str, text: &str) -> PathBuf {
    let root = std::env::temp_dir().join(format!("rankformer-cli-{tag}-{}", std::process::id()));
    for part in ["train", "val", "test"] {
        std::fs::create_dir_all(root.join("toy").join(part)).unwrap();
        std::fs::write(root.join("toy").join(part).join("scene.txt"), text).unwrap();
    }
    root
}

/// Two agents walking straight lines for 25 frames (step 10): 6 windows of 2 targets.
fn straight_walk() -> String {
    walk_at([0.4, 0.4])
}

/// Two agents walking straight along x for 25 frames (step 10, 0.4 s), at `steps[0]` and
/// `steps[1]` metres a frame, agent `a` at `y = a`.
fn walk_at(steps: [f64; 2]) -> String {
    let mut s = String::new();
    for f in 0..25 {
        for (a, step) in (1..=2).zip(steps) {
            s.push_str(&format!(
                "{}.0\t{a}.0\t{}\t{}\n",
                f * 10,
                step * f as f64,
                a
            ));
        }
    }
    s
}

fn run(cmd: &mut Command) -> (i32, String, String) {
    let out = cmd.output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn data(root: &Path) -> [String; 2] {
    ["--data".into(), root.display().to_string()]
}

/// `rankformer data stats --split toy --format json <extra>` on `root`, which must succeed:
/// the parsed record (one part) or list of records, and the raw text for messages.
fn stats_json(root: &Path, extra: &[&str]) -> (serde_json::Value, String) {
    let (code, out, err) = run(bin()
        .args(["data", "stats", "--split", "toy", "--format", "json"])
        .args(extra)
        .args(data(root)));
    assert_eq!(code, 0, "{err}");
    (serde_json::from_str(&out).unwrap(), out)
}

#[test]
fn stats_json_has_windows_and_targets() {
    let root = toy_root("stats", &straight_walk());
    let (v, _) = stats_json(&root, &["--part", "test"]);
    assert_eq!(v["windows"], 6);
    assert_eq!(v["targets"], 12);
    assert_eq!(v["per_file"][0]["frame_step"], 10);
}

#[test]
fn stats_give_the_targets_last_speeds_beside_the_training_parts() {
    // Train and val walk at 1 m/s; in the test part one of the two walks at 2 m/s.
    let root = toy_root("speeds", &walk_at([0.4, 0.4]));
    std::fs::write(root.join("toy/test/scene.txt"), walk_at([0.4, 0.8])).unwrap();
    let (v, out) = stats_json(&root, &[]);
    let near = |x: &serde_json::Value, want: f64| (x.as_f64().unwrap() - want).abs() < 1e-9;
    assert_eq!(v[0]["part"], "train");
    assert!(near(&v[0]["last_speed"]["max"], 1.0), "{out}");
    assert_eq!(v[0]["last_speed"]["targets"], 12);
    assert!(v[0]["above_train_p99"].is_null(), "{out}");
    assert!(near(&v[1]["above_train_p99"], 0.0), "{out}");
    assert!(near(&v[2]["last_speed"]["max"], 2.0), "{out}");
    assert!(near(&v[2]["last_speed"]["median"], 1.0), "{out}");
    assert!(near(&v[2]["above_train_p99"], 0.5), "{out}");
    let (code, table, err) = run(bin()
        .args(["data", "stats", "--split", "toy"])
        .args(data(&root)));
    assert_eq!(code, 0, "{err}");
    assert!(
        table.contains("max 2.00; 50.0% above the train part's p99"),
        "{table}"
    );
    // One observed frame has no last step: no speed figure, and no crash.
    let (v, out) = stats_json(&root, &["--obs", "1"]);
    assert!(
        v[2]["last_speed"].is_null() && v[2]["above_train_p99"].is_null(),
        "{out}"
    );
}

#[test]
fn baselines_are_exact_on_straight_lines() {
    let root = toy_root("eval", &straight_walk());
    for b in ["cv", "linear"] {
        let (code, out, err) = run(bin()
            .args([
                "eval",
                "--baseline",
                b,
                "--split",
                "toy",
                "--format",
                "json",
            ])
            .args(data(&root)));
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        for key in [
            "split", "protocol", "windows", "targets", "k", "top1_ade", "top1_fde", "min_ade",
            "min_fde",
        ] {
            assert!(v.get(key).is_some(), "missing {key} in {out}");
        }
        assert!(v["top1_ade"].as_f64().unwrap() < 1e-9, "{b}: {out}");
        assert_eq!(v["k"], 1);
    }
}

#[test]
fn malformed_file_exits_2_naming_file_and_line() {
    let mut text = straight_walk();
    text.push_str("250.0\t1.0\tNaN\t1.0\n");
    let root = toy_root("bad", &text);
    let (code, _, err) = run(bin()
        .args(["eval", "--baseline", "cv", "--split", "toy"])
        .args(data(&root)));
    assert_eq!(code, 2);
    assert!(
        err.contains("scene.txt:51: x `NaN` is NaN or infinite"),
        "{err}"
    );
}

#[test]
fn missing_split_and_missing_data_are_clear_errors() {
    let root = toy_root("missing", &straight_walk());
    let (code, _, err) = run(bin()
        .args(["data", "stats", "--split", "nope"])
        .args(data(&root)));
    assert_eq!(code, 2);
    assert!(err.contains("no split `nope`"), "{err}");
    let (code, _, err) = run(bin().args(["eval", "--baseline", "cv", "--split", "zara1"]));
    assert_eq!(code, 2);
    assert!(err.contains("RANKFORMER_DATA"), "{err}");
}

#[test]
fn too_short_recordings_are_a_clear_error() {
    let root = toy_root("short", "0\t1\t0\t0\n10\t1\t1\t1\n");
    let (code, _, err) = run(bin()
        .args(["eval", "--baseline", "cv", "--split", "toy"])
        .args(data(&root)));
    assert_eq!(code, 2);
    assert!(err.contains("no file has 20 frames"), "{err}");
}

#[test]
fn synthetic_dataset_needs_no_files_and_is_seeded() {
    let args = [
        "eval",
        "--dataset",
        "synthetic",
        "--baseline",
        "cv",
        "--sim-minutes",
        "3",
        "--format",
        "json",
    ];
    let (code, a, err) = run(bin().args(args));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&a).unwrap();
    assert_eq!(v["split"], "synthetic");
    assert_eq!(v["protocol"], "strict");
    assert!(
        v["windows"].as_u64().unwrap() >= 15 && v["top1_ade"].as_f64().unwrap() > 0.0,
        "{a}"
    );
    let (_, b, _) = run(bin().args(args));
    assert_eq!(a, b, "same seed, same numbers");
    let (_, c, _) = run(bin().args(args).args(["--sim-seed", "5"]));
    assert_ne!(a, c);
}

#[test]
fn csv_dataset_with_header_names_and_scale() {
    let root = std::env::temp_dir().join(format!("rankformer-cli-csv-{}", std::process::id()));
    std::fs::create_dir_all(root.join("test")).unwrap();
    let mut text = String::from("t;car;px;py\n");
    for f in 0..25 {
        for a in 1..=2 {
            text.push_str(&format!(
                "{:.1};{a};{};{}\n",
                f as f64 * 0.5,
                10 * f,
                10 * a
            ));
        }
    }
    std::fs::write(root.join("test").join("cars.csv"), text).unwrap();
    let (code, out, err) = run(bin()
        .args([
            "eval",
            "--dataset",
            "csv",
            "--baseline",
            "cv",
            "--format",
            "json",
            "--header",
            "--delimiter",
            "semicolon",
        ])
        .args([
            "--columns",
            "t,car,px,py",
            "--time-step",
            "0.5",
            "--scale",
            "0.1",
        ])
        .args(data(&root)));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["windows"], 6);
    assert!(v["top1_ade"].as_f64().unwrap() < 1e-9, "{out}");
}

#[test]
fn cache_gives_the_same_numbers_and_follows_file_changes() {
    let root = toy_root("cache", &straight_walk());
    let cache = root.join("windows.cache");
    let args = [
        "eval",
        "--baseline",
        "cv",
        "--split",
        "toy",
        "--format",
        "json",
        "--cache",
    ];
    let (code, first, err) = run(bin().args(args).arg(&cache).args(data(&root)));
    assert_eq!(code, 0, "{err}");
    assert!(cache.is_file());
    let (_, second, _) = run(bin().args(args).arg(&cache).args(data(&root)));
    assert_eq!(first, second);
    // Bend one agent's last step: the cache must not hide the change.
    let mut text = straight_walk();
    text = text.replace("240.0\t1.0\t9.600000000000001\t1", "240.0\t1.0\t12\t1");
    std::fs::write(root.join("toy/test/scene.txt"), &text).unwrap();
    let (_, third, _) = run(bin().args(args).arg(&cache).args(data(&root)));
    assert_ne!(first, third, "stale cache used");
}

#[test]
fn ute_sites_by_name_with_a_renamed_lateral_column() {
    let root = std::env::temp_dir().join(format!("rankformer-cli-ute-{}", std::process::id()));
    std::fs::create_dir_all(&root).unwrap();
    // Two vehicles at constant speed for 25 s, sampled at 0.1 s.
    let mut text = String::from("VehicleID,Time(s),x-axis position(m),lat\n");
    for step in 0..=250 {
        let t = step as f64 * 0.1;
        for (id, v, y) in [(1, 20.0, 1.75), (2, 25.0, 5.25)] {
            text.push_str(&format!("{id},{t:.1},{:.3},{y}\n", v * t));
        }
    }
    for f in ["SQM-W-1.csv", "SQM-N-4_up.csv", "SQM-N-4_down.csv"] {
        std::fs::write(root.join(f), &text).unwrap();
    }
    let base = [
        "eval",
        "--dataset",
        "ute",
        "--baseline",
        "cv",
        "--format",
        "json",
    ];
    let (code, _, err) = run(bin().args(base).args(data(&root)));
    assert_eq!(code, 2);
    assert!(
        err.contains("missing header column `y-axis position(m)`"),
        "{err}"
    );
    let (code, out, err) = run(bin()
        .args(base)
        .args(["--ute-columns", "VehicleID,Time(s),x-axis position(m),lat"])
        .args(data(&root)));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    // 25 s at 0.5 s steps = 51 frames: two 10 s chunks of 2 vehicles each.
    assert_eq!(
        (v["windows"].as_u64(), v["targets"].as_u64()),
        (Some(2), Some(4)),
        "{out}"
    );
    assert!(v["top1_ade"].as_f64().unwrap() < 1e-6, "{out}");
}
