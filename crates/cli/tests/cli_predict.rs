//! `rankformer predict`: a tiny model trained on the simulator predicts the test part, and an
//! independent few-line computation from the CSV and the exported raw data gets exactly
//! `rankformer eval`'s figures. The JSON format carries the same numbers.

mod common;

use common::{SIM, bin, ok, scratch, train_tiny};

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Observed frames of the simulator's vehicle chunks (5 s at 0.5 s a frame).
const OBS: usize = 10;

/// Raw positions `(file, frame, agent) -> (x, y)` and each file's sorted distinct frames.
type Raw = (
    HashMap<(String, i64, i64), [f64; 2]>,
    HashMap<String, Vec<i64>>,
);

fn read_raw(dir: &Path) -> Raw {
    let (mut pos, mut frames) = (HashMap::new(), HashMap::<String, Vec<i64>>::new());
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        for line in std::fs::read_to_string(&path).unwrap().lines() {
            let f: Vec<f64> = line.split('\t').map(|v| v.parse().unwrap()).collect();
            let (frame, agent) = (f[0] as i64, f[1] as i64);
            pos.insert((name.clone(), frame, agent), [f[2], f[3]]);
            frames.entry(name.clone()).or_default().push(frame);
        }
    }
    for f in frames.values_mut() {
        f.sort_unstable();
        f.dedup();
    }
    (pos, frames)
}

/// Per agent: per mode its probability and points (steps in order).
type Predictions = BTreeMap<(String, i64, i64), BTreeMap<usize, (f64, Vec<[f64; 2]>)>>;

fn read_csv(path: &Path) -> Predictions {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "file,start_frame,agent_id,mode,prob,step,x,y"
    );
    let mut out = Predictions::new();
    for line in lines {
        let c: Vec<&str> = line.split(',').collect();
        let key = (
            c[0].to_string(),
            c[1].parse().unwrap(),
            c[2].parse().unwrap(),
        );
        let mode = out.entry(key).or_default().entry(c[3].parse().unwrap());
        let (_, points) = mode.or_insert((c[4].parse().unwrap(), Vec::new()));
        assert_eq!(
            c[5].parse::<usize>().unwrap(),
            points.len() + 1,
            "steps in order"
        );
        points.push([c[6].parse().unwrap(), c[7].parse().unwrap()]);
    }
    out
}

/// Top-1 ADE/FDE and per-agent min ADE/FDE, averaged over agents.
fn recompute(preds: &Predictions, raw: &Raw) -> [f64; 4] {
    let (pos, frames) = raw;
    let mut sums = [0.0; 4];
    for ((file, start, agent), modes) in preds {
        let order = &frames[file];
        let first = order.binary_search(start).unwrap();
        let mut best = (f64::NEG_INFINITY, 0.0, 0.0);
        let (mut min_ade, mut min_fde) = (f64::INFINITY, f64::INFINITY);
        for (prob, points) in modes.values() {
            let errors: Vec<f64> = points
                .iter()
                .enumerate()
                .map(|(s, p)| {
                    let t = pos[&(file.clone(), order[first + OBS + s], *agent)];
                    ((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2)).sqrt()
                })
                .collect();
            let (ade, fde) = (
                errors.iter().sum::<f64>() / errors.len() as f64,
                errors[errors.len() - 1],
            );
            if *prob > best.0 {
                best = (*prob, ade, fde);
            }
            min_ade = min_ade.min(ade);
            min_fde = min_fde.min(fde);
        }
        for (s, v) in sums.iter_mut().zip([best.1, best.2, min_ade, min_fde]) {
            *s += v;
        }
    }
    sums.map(|s| s / preds.len() as f64)
}

#[test]
fn metrics_recomputed_from_the_csv_and_raw_data_match_eval() {
    let dir = scratch("csv");
    let run = train_tiny(&dir, "run", &[]);
    ok(bin()
        .args(["data", "export"])
        .args(SIM)
        .args(["--part", "test", "--out"])
        .arg(dir.join("raw")));
    let csv = dir.join("predictions.csv");
    ok(bin()
        .arg("predict")
        .arg("--run")
        .arg(&run)
        .arg("--out")
        .arg(&csv));
    let eval: serde_json::Value = serde_json::from_str(&ok(bin()
        .arg("eval")
        .arg("--run")
        .arg(&run)
        .args(["--format", "json"])))
    .unwrap();
    let preds = read_csv(&csv);
    assert_eq!(preds.len() as u64, eval["targets"].as_u64().unwrap());
    assert!(
        preds.values().all(|m| m.len() == 3),
        "K = 3 modes per agent"
    );
    let ours = recompute(&preds, &read_raw(&dir.join("raw/test")));
    for (v, name) in ours
        .iter()
        .zip(["top1_ade", "top1_fde", "min_ade", "min_fde"])
    {
        let theirs = eval[name].as_f64().unwrap();
        assert!(
            (v - theirs).abs() < 1e-6,
            "{name}: recomputed {v}, eval {theirs}"
        );
    }
    // Some model better than chance: the recomputed numbers are not trivially equal.
    assert!(ours[2] < ours[0], "min over 3 below top-1: {ours:?}");

    // JSON: the same windows, agents, probabilities and points.
    let json_path = dir.join("predictions.json");
    ok(bin()
        .arg("predict")
        .arg("--run")
        .arg(&run)
        .arg("--out")
        .arg(&json_path));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json_path).unwrap()).unwrap();
    assert_eq!(json["k"], 3);
    let mut from_json = Predictions::new();
    for w in json["windows"].as_array().unwrap() {
        for a in w["agents"].as_array().unwrap() {
            let key = (
                w["file"].as_str().unwrap().to_string(),
                w["start_frame"].as_i64().unwrap(),
                a["agent_id"].as_i64().unwrap(),
            );
            for m in a["modes"].as_array().unwrap() {
                let points = m["points"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
                    .collect();
                from_json.entry(key.clone()).or_default().insert(
                    m["mode"].as_u64().unwrap() as usize,
                    (m["prob"].as_f64().unwrap(), points),
                );
            }
        }
    }
    assert_eq!(from_json.len(), preds.len());
    for (key, modes) in &preds {
        for (k, (prob, points)) in modes {
            let (jp, jpoints) = &from_json[key][k];
            assert!(
                (jp - prob).abs() <= 1e-6 * prob.max(1e-30),
                "{key:?} mode {k}"
            );
            // serde_json's default float parser may differ in the last bit.
            let close = jpoints
                .iter()
                .zip(points)
                .all(|(a, b)| (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
            assert!(close && jpoints.len() == points.len(), "{key:?} mode {k}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn predict_without_a_checkpoint_or_with_a_bad_one_fails_clearly() {
    let dir = scratch("bad");
    let out = bin()
        .args(["predict", "--out"])
        .arg(dir.join("p.csv"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--checkpoint"));
    let junk = dir.join("junk.safetensors");
    std::fs::write(&junk, b"not a checkpoint").unwrap();
    let out = bin()
        .args(["predict", "--checkpoint"])
        .arg(&junk)
        .args(SIM)
        .arg("--out")
        .arg(dir.join("p.csv"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("junk.safetensors"), "{err}");
    assert!(!dir.join("p.csv").exists(), "no output on failure");
    let _ = std::fs::remove_dir_all(&dir);
}
