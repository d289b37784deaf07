//! `rankformer predict --stream`: a replayed file gives, after each completed frame, the
//! predictions `rankformer predict` makes for the window ending there; malformed rows are
//! reported and skipped; the stream ends cleanly with its input.

mod common;

use common::{bin, ok, scratch, trained_on_hand};

use std::io::Write;
use std::path::Path;
use std::process::Stdio;

fn stream(run: &Path, input: &str) -> (i32, String, String) {
    let mut child = bin()
        .args(["predict", "--stream", "--run"])
        .arg(run)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

#[test]
fn a_replayed_file_streams_the_predictions_of_predict() {
    let dir = scratch("stream");
    let run = trained_on_hand(&dir, &[]);
    let text = std::fs::read_to_string(dir.join("data/hand/test/hand.txt")).unwrap();
    let preds = dir.join("p.json");
    ok(bin()
        .args(["predict", "--run"])
        .arg(&run)
        .arg("--out")
        .arg(&preds));
    let reference: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&preds).unwrap()).unwrap();

    // The file as a tracker would send it, with a header, a malformed row and a repeated row.
    let mut input = String::from("frame,agent_id,x,y\n");
    for (i, line) in text.lines().enumerate() {
        input.push_str(&line.replace('\t', ","));
        input.push('\n');
        if i == 7 {
            input.push_str("20,9,oops,1\n");
            input.push_str(line);
            input.push('\n');
        }
    }
    let (code, out, err) = stream(&run, &input);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("line 10: x `oops` is not a number; skipped"),
        "{err}"
    );
    assert!(err.contains("line 11: agent"), "{err}");
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object a line"))
        .collect();
    assert_eq!(lines.len(), 25, "one line per completed frame");
    assert_eq!(lines[0]["after_frame"], 0);
    assert_eq!(lines[0]["agents"].as_array().unwrap().len(), 0);
    assert_eq!(lines[0]["too_short"].as_array().unwrap().len(), 3);
    // Every window of `predict` ends at frame start + 70: the stream's line for that frame
    // holds the same modes for the same agents.
    let mut compared = 0;
    for w in reference["windows"].as_array().unwrap() {
        let last = w["start_frame"].as_i64().unwrap() + 70;
        let line = lines
            .iter()
            .find(|l| l["after_frame"].as_i64() == Some(last))
            .unwrap();
        for a in w["agents"].as_array().unwrap() {
            let s = line["agents"]
                .as_array()
                .unwrap()
                .iter()
                .find(|s| s["agent_id"] == a["agent_id"])
                .expect("the stream predicts every target");
            for (k, mode) in a["modes"].as_array().unwrap().iter().enumerate() {
                let (p, q) = (
                    mode["prob"].as_f64().unwrap(),
                    s["probs"][k].as_f64().unwrap(),
                );
                assert!((p - q).abs() < 1e-5, "prob {p} ≠ {q}");
                for (pt, st) in mode["points"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .zip(s["modes"][k].as_array().unwrap())
                {
                    for c in 0..2 {
                        let (u, v) = (pt[c].as_f64().unwrap(), st[c].as_f64().unwrap());
                        assert!((u - v).abs() < 1e-4, "window ending {last}: {u} ≠ {v}");
                    }
                }
            }
            compared += 1;
        }
    }
    assert!(compared >= 4, "{compared} agents compared");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_stream_benchmark_runs_and_refuses_an_empty_scene() {
    let out = ok(bin().args(["bench", "stream", "--agents", "3", "--frames", "20"]));
    assert!(
        out.contains("stream: 3 agents, K = 6, 13 timed frames"),
        "{out}"
    );
    let status = bin()
        .args(["bench", "stream", "--agents", "0"])
        .output()
        .unwrap();
    assert_eq!(status.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&status.stderr).contains("--agents must be positive"));
}
