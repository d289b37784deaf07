//! `mpirun -n 2 rankformer train --distributed` against one process with the same global
//! batch and seed: the parameters after a few steps agree within 1e-5 (relative, per
//! tensor); a rank whose data is unreadable stops the whole job with a message naming it;
//! a rank killed mid-run stops the job, and `--resume` finishes it to the same weights.
//! Built only with the `mpi` feature (`.ci/run` installs Open MPI and runs it).
#![cfg(feature = "mpi")]

mod common;

use common::scratch;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_rankformer");

const TINY: &str = r#"
[model]
d_model = 16
heads = 2
ffn = 32
enc_layers = 1
dec_layers = 1
k = 3
bias_hidden = 8

[train]
seed = 5
epochs = 2
batch_scenes = 4
warmup_steps = 2
checkpoint_seconds = 0.0
# One tape a rank: the comparison is of the MPI split alone (in-process shards regroup the
# same windows, which moves the sums by rounding; cli_train checks shards on their own).
shards = 1
"#;

fn train_args(config: &Path, out: &Path) -> Vec<String> {
    let mut a: Vec<String> = [
        "train",
        "--dataset",
        "synthetic",
        "--sim-minutes",
        "4",
        "--quiet",
    ]
    .map(String::from)
    .into();
    a.extend(["--config".into(), config.display().to_string()]);
    a.extend(["--out".into(), out.display().to_string()]);
    a
}

fn mpirun(n: usize) -> Command {
    let mut c = Command::new("mpirun");
    c.args(["--oversubscribe", "-n", &n.to_string()])
        .env("RAYON_NUM_THREADS", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .env_remove("RANKFORMER_DATA");
    c
}

/// Runs `cmd` to the end within `limit`; returns (exit code, stderr).
fn finish(cmd: &mut Command, limit: Duration) -> (i32, String) {
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let mut err = String::new();
            std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
            return (status.code().unwrap_or(-1), err);
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!("{cmd:?} still running after {limit:?}: a hang");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The model's tensors (not the optimiser's) of a checkpoint, by name.
fn weights(path: &Path) -> Vec<(String, Vec<f32>)> {
    let file = nn::weights::read_tensors(path).unwrap();
    let mut w: Vec<(String, Vec<f32>)> = file
        .tensors
        .into_iter()
        .filter(|(name, _)| !name.starts_with("optimizer."))
        .map(|(name, t)| (name, t.data().to_vec()))
        .collect();
    w.sort_by(|a, b| a.0.cmp(&b.0));
    w
}

/// Biases whose gradient is (nearly) zero because softmax ignores a shift of its inputs: the
/// keys' bias (`q·(k + b)` adds `q·b` to every key of a query alike), the output bias of the
/// bias MLPs (one constant per head over all keys) and of the scoring MLP (one constant over
/// all modes), and the first-layer biases of those MLPs (they act mostly through the same
/// shift). AdamW divides a gradient by its own running magnitude, so on these float rounding
/// alone makes full-size steps that differ between one process and two ranks; they cannot
/// change any output, which the prediction comparison checks.
fn shift_invariant(name: &str) -> bool {
    [
        "spatial_bias.0.bias",
        "spatial_bias.2.bias",
        "modal_bias.2.bias",
        "score.0.bias",
        "score.2.bias",
    ]
    .iter()
    .any(|s| name.ends_with(s))
}

/// Every parameter within 1e-5 relative (per tensor; near-zero tensors against the norm of
/// entries of 0.01), but the shift-invariant biases; of the
/// fused `kv.bias` only the values' half (the keys' half is shift-invariant).
fn assert_close(a: &Path, b: &Path) {
    let (wa, wb) = (weights(a), weights(b));
    assert_eq!(wa.len(), wb.len());
    let mut compared = 0;
    for ((na, ta), (nb, tb)) in wa.iter().zip(&wb) {
        assert_eq!(na, nb);
        if shift_invariant(na) {
            continue;
        }
        let (ta, tb) = if na.ends_with("kv.bias") {
            (&ta[ta.len() / 2..], &tb[tb.len() / 2..])
        } else {
            (&ta[..], &tb[..])
        };
        let diff: f64 = ta
            .iter()
            .zip(tb)
            .map(|(x, y)| ((x - y) as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        let norm: f64 = ta.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
        // Relative to the tensor's norm; tensors still near zero (biases) get the floor of
        // a tensor whose entries are all 0.01.
        let floor = 1e-2 * (ta.len() as f64).sqrt();
        assert!(
            diff <= 1e-5 * norm.max(floor),
            "{na}: |Δ| {diff:e} against |w| {norm:e}"
        );
        compared += ta.len();
    }
    let total: usize = wa.iter().map(|w| w.1.len()).sum();
    assert!(
        compared * 100 >= total * 99,
        "compared {compared} of {total} numbers"
    );
}

/// Both checkpoints' predictions on the simulator's test part: every mode's points within
/// 1e-5 of the scene's scale, every probability within 1e-5.
fn assert_same_predictions(a: &Path, b: &Path, dir: &Path) {
    let predict = |ckpt: &Path, out: &Path| {
        let (code, err) = finish(
            Command::new(BIN)
                .args([
                    "predict",
                    "--dataset",
                    "synthetic",
                    "--sim-minutes",
                    "4",
                    "--checkpoint",
                ])
                .arg(ckpt)
                .arg("--out")
                .arg(out)
                .env("RAYON_NUM_THREADS", "1"),
            Duration::from_secs(120),
        );
        assert_eq!(code, 0, "{err}");
        std::fs::read_to_string(out).unwrap()
    };
    let (pa, pb) = (
        predict(a, &dir.join("a.csv")),
        predict(b, &dir.join("b.csv")),
    );
    let rows = |t: &str| -> Vec<Vec<f64>> {
        t.lines()
            .skip(1)
            .map(|l| l.split(',').skip(4).map(|v| v.parse().unwrap()).collect())
            .collect()
    };
    let (ra, rb) = (rows(&pa), rows(&pb));
    assert_eq!(ra.len(), rb.len());
    let scale = ra
        .iter()
        .map(|r| r[2].abs().max(r[3].abs()))
        .fold(1.0, f64::max);
    for (x, y) in ra.iter().zip(&rb) {
        assert!((x[0] - y[0]).abs() <= 1e-5, "probabilities {x:?} {y:?}");
        assert!(
            (x[2] - y[2]).abs() <= 1e-5 * scale && (x[3] - y[3]).abs() <= 1e-5 * scale,
            "{x:?} {y:?}"
        );
    }
}

#[test]
fn two_ranks_match_one_process_with_the_same_global_batch() {
    let dir = scratch("match");
    let config = dir.join("tiny.toml");
    std::fs::write(&config, TINY).unwrap();
    let (one, two) = (dir.join("one"), dir.join("two"));
    let (code, err) = finish(
        Command::new(BIN)
            .args(train_args(&config, &one))
            .env("RAYON_NUM_THREADS", "1")
            .env_remove("RANKFORMER_DATA"),
        Duration::from_secs(300),
    );
    assert_eq!(code, 0, "{err}");
    let (code, err) = finish(
        mpirun(2)
            .arg(BIN)
            .args(train_args(&config, &two))
            .arg("--distributed"),
        Duration::from_secs(300),
    );
    assert_eq!(code, 0, "{err}");
    assert_close(&one.join("last.safetensors"), &two.join("last.safetensors"));
    assert_same_predictions(
        &one.join("last.safetensors"),
        &two.join("last.safetensors"),
        &dir,
    );
    // Validation is sharded and reduced: the same figures (to float order).
    let csv = |d: &Path| std::fs::read_to_string(d.join("metrics.csv")).unwrap();
    let (a, b) = (csv(&one), csv(&two));
    assert_eq!(a.lines().count(), b.lines().count());
    for (la, lb) in a.lines().skip(1).zip(b.lines().skip(1)) {
        let fa: Vec<f64> = la.split(',').map(|v| v.parse().unwrap()).collect();
        let fb: Vec<f64> = lb.split(',').map(|v| v.parse().unwrap()).collect();
        // epoch, step, losses, ε, lr, val top-1/min ADE/FDE (not the wall time).
        for (x, y) in fa.iter().zip(&fb).take(fa.len() - 1) {
            assert!((x - y).abs() <= 1e-4 * x.abs().max(1e-3), "{la}\n{lb}");
        }
    }
    let res: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(two.join("resources.json")).unwrap())
            .unwrap();
    assert_eq!(res["ranks"], 2);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_rank_with_unreadable_data_stops_the_job_naming_the_rank() {
    let dir = scratch("bad");
    let config = dir.join("tiny.toml");
    std::fs::write(&config, TINY).unwrap();
    let out = dir.join("run");
    let mut good = train_args(&config, &out);
    good.push("--distributed".into());
    let mut bad: Vec<String> = ["train", "--data", "/nonexistent/data", "--split", "zara1"]
        .map(String::from)
        .into();
    bad.extend(["--config".into(), config.display().to_string()]);
    bad.extend([
        "--out".into(),
        out.display().to_string(),
        "--distributed".into(),
    ]);
    // MPMD: rank 0 has good data, rank 1 a path that does not exist.
    let (code, err) = finish(
        mpirun(1)
            .arg(BIN)
            .args(&good)
            .args([":", "-n", "1"])
            .arg(BIN)
            .args(&bad),
        Duration::from_secs(120),
    );
    assert_ne!(code, 0);
    assert!(
        err.contains("rank 1 of 2") && err.contains("/nonexistent/data"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_killed_rank_stops_the_job_and_resume_finishes_it_exactly() {
    let dir = scratch("kill");
    let config = dir.join("tiny.toml");
    std::fs::write(&config, TINY).unwrap();
    let (whole, killed) = (dir.join("whole"), dir.join("killed"));
    let distributed = |out: &Path| {
        let mut c = mpirun(2);
        c.arg(BIN)
            .args(train_args(&config, out))
            .arg("--distributed");
        c
    };
    let (code, err) = finish(&mut distributed(&whole), Duration::from_secs(300));
    assert_eq!(code, 0, "{err}");

    let mut job = distributed(&killed)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the first checkpoint, then kill one rank's process.
    let start = Instant::now();
    while !killed.join("last.safetensors").exists() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no checkpoint appeared"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let pattern = format!("out {}", killed.display());
    let status = Command::new("pkill")
        .args(["-KILL", "-n", "-f", &pattern])
        .status()
        .unwrap();
    assert!(status.success(), "no rank process found to kill");
    let start = Instant::now();
    let code = loop {
        if let Some(s) = job.try_wait().unwrap() {
            break s.code().unwrap_or(-1);
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the job hung after a rank died"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_ne!(code, 0, "the job must fail when a rank dies");
    let mut resume = distributed(&killed);
    resume.arg("--resume");
    let (code, err) = finish(&mut resume, Duration::from_secs(300));
    assert_eq!(code, 0, "{err}");
    assert_close(
        &whole.join("last.safetensors"),
        &killed.join("last.safetensors"),
    );
    let _ = std::fs::remove_dir_all(&dir);
}
