//! `rankformer train` and `rankformer eval --run` end to end on the built-in simulator:
//! exact resume after SIGKILL, divergence and contradiction errors, the eval table.

mod common;

use common::{TINY_MODEL, bin, scratch, weight_bits};

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Short epochs for the tiny model: every step checkpointed so a kill lands mid-epoch.
const TRAIN: &str = r#"
[train]
seed = 7
epochs = 3
batch_scenes = 2
eval_batch_scenes = 16
warmup_steps = 5
checkpoint_seconds = 0.0
"#;

fn config_file(dir: &Path, extra: &str) -> PathBuf {
    let path = dir.join("tiny.toml");
    std::fs::write(&path, format!("{TINY_MODEL}{TRAIN}{extra}")).unwrap();
    path
}

fn train_cmd(config: &Path, out: &Path) -> Command {
    let mut c = sim_train_cmd(config, out, "4");
    c.arg("--quiet");
    c
}

/// `rankformer train` of `config` into `out` on `minutes` of the simulator, progress printed.
fn sim_train_cmd(config: &Path, out: &Path, minutes: &str) -> Command {
    let mut c = bin();
    c.args(["train", "--dataset", "synthetic", "--sim-minutes", minutes])
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(out);
    c
}

fn run(cmd: &mut Command) -> (i32, String, String) {
    let out = cmd.output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// metrics.csv without the wall-clock column.
fn metrics_without_time(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("metrics.csv"))
        .unwrap()
        .lines()
        .map(|l| l.rsplit_once(',').unwrap().0.to_string())
        .collect()
}

fn state(path: &Path) -> Option<serde_json::Value> {
    let meta = nn::weights::read_metadata(path).ok()?;
    serde_json::from_str(meta.get("rankformer.state")?).ok()
}

#[test]
fn a_run_killed_mid_epoch_resumes_to_the_same_numbers() {
    killed_run_resumes_exactly("resume", "");
}

/// The averaged weights (`train.ema_decay`) are part of what a kill must not lose.
#[test]
fn a_run_with_averaged_weights_resumes_to_the_same_numbers() {
    killed_run_resumes_exactly("resume-ema", "ema_decay = 0.9\n");
}

/// Windows played backwards (`train.reverse_augment`) are drawn from the step's seed: a kill
/// must not change which are.
#[test]
fn a_run_with_time_reversal_resumes_to_the_same_numbers() {
    killed_run_resumes_exactly("resume-reverse", "reverse_augment = 0.5\n");
}

/// Time reversal trains on other windows: the same seed gives another run with it on.
#[test]
fn time_reversal_changes_what_is_trained() {
    option_changes_what_is_trained("reverse-differs", "reverse_augment = 1.0\n");
}

/// Paces (`train.pace_augment`) are drawn from the step's seed: a kill must not change which
/// windows are walked faster or slower.
#[test]
fn a_run_with_changes_of_pace_resumes_to_the_same_numbers() {
    killed_run_resumes_exactly("resume-pace", "pace_augment = 1.6\n");
}

/// A change of pace trains on other windows: the same seed gives another run with it on.
#[test]
fn changes_of_pace_change_what_is_trained() {
    option_changes_what_is_trained("pace-differs", "pace_augment = 1.6\n");
}

/// Observation noise (`train.obs_noise`) is drawn from the step's seed: a kill must not
/// change which positions are moved, or by how much.
#[test]
fn a_run_with_observation_noise_resumes_to_the_same_numbers() {
    killed_run_resumes_exactly("resume-noise", "obs_noise = 0.05\n");
}

/// Observation noise trains on other inputs: the same seed gives another run with it on.
#[test]
fn observation_noise_changes_what_is_trained() {
    option_changes_what_is_trained("noise-differs", "obs_noise = 0.05\n");
}

/// Noise that keeps the last three observed positions (`train.obs_noise_exact`) moves
/// fewer of them: another run than noise on all but the last, and a kill still resumes to
/// the same numbers.
#[test]
fn observation_noise_on_the_older_history_only_is_its_own_run() {
    configs_train_differently(
        "noise-exact-differs",
        "obs_noise = 0.05\n",
        "obs_noise = 0.05\nobs_noise_exact = 3\n",
    );
    killed_run_resumes_exactly(
        "resume-noise-exact",
        "obs_noise = 0.05\nobs_noise_exact = 3\n",
    );
}

/// Partial targets (`train.partial_targets`) add agents who leave the view to the loss: the
/// same seed gives another run.
#[test]
fn partial_targets_change_what_is_trained() {
    option_changes_what_is_trained("partial-differs", "partial_targets = 2\n");
}

/// Evolving winner-takes-all weights the modes otherwise: the same seed gives another run.
#[test]
fn evolving_winner_mixing_changes_what_is_trained() {
    option_changes_what_is_trained("evolving-differs", "winner_mixing = \"evolving\"\n");
}

/// `train.min_targets` cuts the training part alone: more targets a window leave fewer
/// training windows, and the validation windows stay those of the data's cut.
#[test]
fn min_targets_cuts_the_training_windows_only() {
    let dir = scratch("min-targets");
    let counts: Vec<(usize, usize)> = ["", "min_targets = 8\n"]
        .iter()
        .enumerate()
        .map(|(i, extra)| {
            let config = config_file(&dir, extra);
            let mut cmd = sim_train_cmd(&config, &dir.join(format!("run{i}")), "4");
            let (code, o, err) = run(cmd.args(["--epochs", "1"]));
            assert_eq!(code, 0, "{o}{err}");
            let line = o
                .lines()
                .find(|l| l.contains(" training / "))
                .unwrap_or_else(|| panic!("no window counts in {o}"));
            let numbers: Vec<usize> = line
                .split(|c: char| !c.is_ascii_digit())
                .filter_map(|w| w.parse().ok())
                .collect();
            (numbers[0], numbers[1])
        })
        .collect();
    let [(train_all, val_all), (train_cut, val_cut)] = counts[..] else {
        unreachable!()
    };
    assert!(train_cut < train_all, "{counts:?}");
    assert_eq!(val_cut, val_all, "{counts:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Trains the same seed without and with `train_extra` in the `[train]` table and asserts
/// that some epoch's figures differ.
fn option_changes_what_is_trained(name: &str, train_extra: &str) {
    configs_train_differently(name, "", train_extra);
}

/// Trains the same seed with `base` and with `train_extra` added to the `[train]` table and
/// asserts that some epoch's validation figures differ.
fn configs_train_differently(name: &str, base: &str, train_extra: &str) {
    let dir = scratch(name);
    let runs: Vec<Vec<String>> = [base, train_extra]
        .iter()
        .enumerate()
        .map(|(i, extra)| {
            let config = config_file(&dir, extra);
            let out = dir.join(format!("run{i}"));
            let (code, o, err) = run(&mut train_cmd(&config, &out));
            assert_eq!(code, 0, "{o}{err}");
            metrics_without_time(&out)
        })
        .collect();
    assert_eq!(runs[0].len(), runs[1].len());
    assert_ne!(
        runs[0][1..],
        runs[1][1..],
        "`{train_extra}` left every epoch's figures unchanged"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Trains one run whole and one killed mid-epoch and resumed, `train_extra` added to the
/// `[train]` table, and compares their metrics and checkpoints bit for bit.
fn killed_run_resumes_exactly(name: &str, train_extra: &str) {
    let dir = scratch(name);
    let config = config_file(&dir, train_extra);
    let (whole, broken) = (dir.join("whole"), dir.join("broken"));
    let (code, out, err) = run(&mut train_cmd(&config, &whole));
    assert_eq!(code, 0, "uninterrupted run failed: {out}{err}");

    let mut child = train_cmd(&config, &broken)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let last = broken.join("last.safetensors");
    let start = Instant::now();
    loop {
        if let Some(s) = state(&last)
            && s["epoch"].as_u64() >= Some(1)
            && s["batch_in_epoch"].as_u64() >= Some(1)
        {
            child.kill().unwrap(); // SIGKILL on Unix
            break;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run finished before it could be killed mid-epoch"
        );
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "no mid-epoch checkpoint appeared"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child.wait().unwrap();
    // What the kill left on disk is a whole, loadable checkpoint from the middle of an epoch.
    let s = state(&last).expect("the checkpoint is readable after SIGKILL");
    assert!(!s["finished"].as_bool().unwrap());
    assert!(s["step"].as_u64().unwrap() > 0);
    eprintln!(
        "killed at epoch {} batch {} (step {})",
        s["epoch"], s["batch_in_epoch"], s["step"]
    );

    let (code, out, err) = run(train_cmd(&config, &broken).arg("--resume"));
    assert_eq!(code, 0, "resume failed: {out}{err}");
    assert_eq!(metrics_without_time(&whole), metrics_without_time(&broken));
    assert_eq!(metrics_without_time(&whole).len(), 4, "header and 3 epochs");
    for file in ["last.safetensors", "best.safetensors"] {
        assert!(
            weight_bits(&whole.join(file)) == weight_bits(&broken.join(file)),
            "{file} differs between the uninterrupted and the resumed run"
        );
    }

    // Resuming with a contradicting flag names the field.
    let (code, _, err) = run(train_cmd(&config, &broken).args(["--resume", "--k", "4"]));
    assert_eq!(code, 2);
    assert!(err.contains("model.k"), "{err}");
    // A fresh run into a used directory is refused.
    let (code, _, err) = run(&mut train_cmd(&config, &broken));
    assert_eq!(code, 2);
    assert!(err.contains("--resume"), "{err}");

    // eval --run reads the run's data and prints the model beside the baselines.
    let (code, out, err) = run(bin()
        .args(["eval", "--format", "json", "--run"])
        .arg(&whole));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["model"], "rankformer");
    assert_eq!(v["part"], "test");
    assert_eq!(v["k"], 3);
    assert!(v["targets"].as_u64().unwrap() > 0);
    assert!(v["top1_ade"].as_f64().unwrap() >= v["min_ade"].as_f64().unwrap());
    let names: Vec<&str> = v["baselines"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["model"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["cv", "linear"]);
    assert_eq!(v["baselines"][0]["targets"], v["targets"]);

    // best.safetensors holds the weights that validation scored (with `ema_decay`, the
    // averaged ones): evaluated on the validation part, it gives the best epoch's figure.
    let (code, out, err) = run(bin()
        .args(["eval", "--format", "json", "--part", "val", "--run"])
        .arg(&whole));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["part"], "val");
    let best_val = metrics_without_time(&whole)[1..]
        .iter()
        .map(|l| l.split(',').nth(7).unwrap().parse::<f64>().unwrap())
        .fold(f64::INFINITY, f64::min);
    let evaluated = v["top1_ade"].as_f64().unwrap();
    assert!(
        (evaluated - best_val).abs() < 6e-5,
        "best.safetensors validates at {evaluated}, metrics.csv's best epoch at {best_val}"
    );
    // The table names the part it scored.
    let (code, out, err) = run(bin().args(["eval", "--part", "val", "--run"]).arg(&whole));
    assert_eq!(code, 0, "{err}");
    assert!(
        out.lines().next().unwrap_or("").contains(" val (protocol"),
        "{out}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_diverging_run_stops_and_names_the_step() {
    let dir = scratch("nan");
    let config = config_file(&dir, "lr = 1e30\n");
    let (code, _, err) = run(&mut train_cmd(&config, &dir.join("run")));
    assert_eq!(code, 2, "{err}");
    eprintln!("{err}");
    assert!(
        err.contains("training diverged") && err.contains("at step"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_configs_are_refused_with_the_field_named() {
    let dir = scratch("badcfg");
    let config = config_file(&dir, "clip_norm = -1.0\n");
    let (code, _, err) = run(&mut train_cmd(&config, &dir.join("run")));
    assert_eq!(code, 2);
    assert!(err.contains("train.clip_norm"), "{err}");
    let config = config_file(&dir, "obs_noise = -0.1\n");
    let (code, _, err) = run(&mut train_cmd(&config, &dir.join("run-noise")));
    assert_eq!(code, 2);
    assert!(err.contains("train.obs_noise"), "{err}");
    let config = config_file(&dir, "obs_noise = 0.05\nobs_noise_exact = 0\n");
    let (code, _, err) = run(&mut train_cmd(&config, &dir.join("run-exact")));
    assert_eq!(code, 2);
    assert!(
        err.contains("train.obs_noise_exact: must lie in [1, 1000]"),
        "{err}"
    );
    let config = config_file(&dir, "clip_norm = 0.0\n");
    let (code, _, err) = run(&mut train_cmd(&config, &dir.join("run0")));
    assert_eq!(code, 2);
    assert!(err.contains("train.clip_norm: must be positive"), "{err}");
    let config = config_file(&dir, "learning_rate = 1.0\n");
    let (code, _, err) = run(&mut train_cmd(&config, &dir.join("run2")));
    assert_eq!(code, 2);
    assert!(err.contains("learning_rate"), "{err}");
    // A learning rate that blows the loss up (finite) stops the run instead of ending it
    // with exit 0 and garbage weights.
    let config = config_file(&dir, "lr = 10.0\n");
    let (code, _, err) = run(&mut train_cmd(&config, &dir.join("run4")));
    assert_ne!(code, 0);
    assert!(err.contains("training diverged"), "{err}");
    let config = config_file(&dir, "reverse_augment = 1.5\n");
    let (code, _, err) = run(&mut train_cmd(&config, &dir.join("run5")));
    assert_eq!(code, 2);
    assert!(
        err.contains("train.reverse_augment: must lie in [0, 1]"),
        "{err}"
    );
    for bad in ["0.5", "5.0", "nan"] {
        let config = config_file(&dir, &format!("pace_augment = {bad}\n"));
        let (code, _, err) = run(&mut train_cmd(&config, &dir.join("run7")));
        assert_eq!(code, 2);
        assert!(
            err.contains("train.pace_augment: must lie in [1, 4]"),
            "{err}"
        );
    }
    let config = config_file(&dir, "partial_targets = 1000\n");
    let (code, _, err) = run(&mut train_cmd(&config, &dir.join("run8")));
    assert_eq!(code, 2);
    assert!(
        err.contains("train.partial_targets = 1000 asks for more future frames"),
        "{err}"
    );
    let config = config_file(&dir, "min_targets = 0\n");
    let (code, _, err) = run(&mut train_cmd(&config, &dir.join("run9")));
    assert_eq!(code, 2);
    assert!(
        err.contains("train.min_targets: must be at least 1"),
        "{err}"
    );
    let config = config_file(&dir, "ranker_temperature = 0.0\n");
    let (code, _, err) = run(&mut train_cmd(&config, &dir.join("run3")));
    assert_eq!(code, 2);
    assert!(err.contains("train.ranker_temperature"), "{err}");
    let config = config_file(&dir, "winner_mixing = \"softest\"\n");
    let (code, _, err) = run(&mut train_cmd(&config, &dir.join("run6")));
    assert_eq!(code, 2);
    assert!(
        err.contains("winner_mixing") && err.contains("evolving"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_step_too_big_for_the_memory_is_refused_before_anything_runs() {
    // About 800 GiB by the estimate (`rankformer::memory`): within the parameter cap, but a
    // batch of every window with no agent cap, 256 modes and 1024 neighbour tokens. It used
    // to end in the kernel's OOM killer.
    const NEED: f64 = 800.0 * (1u64 << 30) as f64;
    if rankformer::memory::available_bytes().is_none_or(|b| b > NEED) {
        eprintln!("skipped: this machine's available memory is unknown or above 800 GiB");
        return;
    }
    let dir = scratch("memory");
    let path = dir.join("huge.toml");
    std::fs::write(
        &path,
        "[model]\nk = 256\nneighbours = 1024\nffn = 20000\n\
         [train]\nbatch_scenes = 1000000\nmax_agents = 1000000\n",
    )
    .unwrap();
    let out = dir.join("run");
    let mut cmd = sim_train_cmd(&path, &out, "60");
    cmd.arg("--quiet");
    let (code, _, err) = run(&mut cmd);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("a training step of 360 windows")
            && err.contains("model.ffn = 20000")
            && err.contains("train.batch_scenes")
            && err.contains("GiB of memory is available"),
        "{err}"
    );
    assert!(!out.join("config.toml").exists(), "nothing is written");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn model_sizes_the_data_decides_are_refused_when_they_disagree() {
    let dir = scratch("datadecided");
    let path = dir.join("frames.toml");
    std::fs::write(&path, format!("{TINY_MODEL}obs = 11\ndt = 0.1\n{TRAIN}")).unwrap();
    let (code, _, err) = run(&mut train_cmd(&path, &dir.join("run")));
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("model.obs = 11 but the data observes 10 frames"),
        "{err}"
    );
    assert!(
        err.contains("model.dt = 0.1 but the data's frames are 0.5 s apart"),
        "{err}"
    );
    // Values that agree with the data are fine.
    std::fs::write(&path, format!("{TINY_MODEL}obs = 10\ndt = 0.5\n{TRAIN}")).unwrap();
    let (code, _, err) = run(&mut train_cmd(&path, &dir.join("run2")));
    assert_eq!(code, 0, "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_empty_split_is_refused() {
    let dir = scratch("empty");
    let root = dir.join("data");
    for part in ["train", "val", "test"] {
        std::fs::create_dir_all(root.join("toy").join(part)).unwrap();
    }
    // Too short for one window of 8 + 12 frames.
    let text: String = (0..5)
        .map(|f| format!("{}\t1\t{}\t0\n", f * 10, f as f64 * 0.4))
        .collect();
    for part in ["train", "val", "test"] {
        std::fs::write(root.join("toy").join(part).join("a.txt"), &text).unwrap();
    }
    let (code, _, err) = run(bin()
        .args(["train", "--quiet", "--split", "toy", "--data"])
        .arg(&root)
        .arg("--out")
        .arg(dir.join("run")));
    assert_eq!(code, 2);
    assert!(err.contains("window"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn all_splits_prints_the_five_split_table_with_the_average() {
    let dir = scratch("allsplits");
    let config = config_file(&dir, "");
    let runs = dir.join("runs");
    for (i, split) in ["eth", "hotel", "univ", "zara1", "zara2"]
        .iter()
        .enumerate()
    {
        let mut cmd = train_cmd(&config, &runs.join(split));
        cmd.args(["--epochs", "1", "--seed", &i.to_string()]);
        let (code, out, err) = run(&mut cmd);
        assert_eq!(code, 0, "{split}: {out}{err}");
    }
    let (code, out, err) = run(bin().args(["eval", "--all-splits", "--run"]).arg(&runs));
    assert_eq!(code, 0, "{err}");
    let lines: Vec<&str> = out.lines().collect();
    // Title, header, five rows (each run's own data label), the average.
    assert_eq!(lines.len(), 8, "{out}");
    assert!(lines[7].trim_start().starts_with("average"), "{out}");
    let (code, out, _) = run(bin()
        .args(["eval", "--all-splits", "--format", "json", "--run"])
        .arg(&runs));
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 5);
    // A missing split is one clear error naming the file.
    std::fs::remove_dir_all(runs.join("hotel")).unwrap();
    let (code, _, err) = run(bin().args(["eval", "--all-splits", "--run"]).arg(&runs));
    assert_eq!(code, 2);
    assert!(err.contains("hotel"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn seed_sets_the_training_seed_and_sim_seed_the_simulators() {
    let dir = scratch("seed");
    let config = config_file(&dir, "");
    let read = |out: &Path| -> RunConfigView {
        let text = std::fs::read_to_string(out.join("config.toml")).unwrap();
        let v: toml::Table = text.parse().unwrap();
        RunConfigView {
            train_seed: v["train"]["seed"].as_integer().unwrap(),
            sim_seed: v["data"]["seed"].as_integer().unwrap(),
            metrics: metrics_without_time(out),
        }
    };
    let mut runs = Vec::new();
    for (i, extra) in [
        &["--seed", "11"][..],
        &["--seed", "12"],
        &["--seed", "11", "--sim-seed", "3"],
    ]
    .iter()
    .enumerate()
    {
        let out = dir.join(format!("run{i}"));
        let (code, _, err) = run(train_cmd(&config, &out)
            .args(["--epochs", "1"])
            .args(*extra));
        assert_eq!(code, 0, "{err}");
        runs.push(read(&out));
    }
    assert_eq!((runs[0].train_seed, runs[0].sim_seed), (11, 0));
    assert_eq!((runs[1].train_seed, runs[1].sim_seed), (12, 0));
    assert_eq!((runs[2].train_seed, runs[2].sim_seed), (11, 3));
    // Another training seed on the same data trains another model.
    assert_ne!(runs[0].metrics, runs[1].metrics);
    let _ = std::fs::remove_dir_all(&dir);
}

struct RunConfigView {
    train_seed: i64,
    sim_seed: i64,
    metrics: Vec<String>,
}

/// The tiny config with six windows a step (so that four shards are four) cut into `shards`.
fn six_window_steps(dir: &Path, shards: usize) -> PathBuf {
    let train = TRAIN.replace("batch_scenes = 2", "batch_scenes = 6");
    assert_ne!(train, TRAIN, "the step's batch is set");
    let path = dir.join(format!("shards{shards}.toml"));
    std::fs::write(&path, format!("{TINY_MODEL}{train}shards = {shards}\n")).unwrap();
    path
}

/// In-process data parallelism: with `train.shards = 2` (as many shards as threads) and 4
/// (more: the workers take the next shard as they are free) a run on 1 thread and on 2
/// threads writes byte-identical checkpoints and the same metrics, validation included (the
/// shards, not the threads, fix the numbers), and the shards are real: one shard gives other
/// weights.
#[test]
fn shards_give_the_same_run_on_one_and_two_threads() {
    let dir = scratch("shards");
    let mut two_shards = Vec::new();
    for shards in [2, 4] {
        let config = six_window_steps(&dir, shards);
        let mut runs = Vec::new();
        for threads in ["1", "2"] {
            let out = dir.join(format!("shards{shards}-threads{threads}"));
            let (code, _, err) = run(train_cmd(&config, &out).env("RAYON_NUM_THREADS", threads));
            assert_eq!(code, 0, "{err}");
            runs.push(out);
        }
        assert_eq!(
            std::fs::read(runs[0].join("best.safetensors")).unwrap(),
            std::fs::read(runs[1].join("best.safetensors")).unwrap(),
            "shards = {shards}"
        );
        assert_eq!(
            metrics_without_time(&runs[0]),
            metrics_without_time(&runs[1]),
            "shards = {shards}"
        );
        if shards == 2 {
            two_shards = runs;
        }
    }
    let runs = two_shards;
    let one = six_window_steps(&dir, 1);
    let out = dir.join("one-shard");
    let (code, _, err) = run(train_cmd(&one, &out).env("RAYON_NUM_THREADS", "2"));
    assert_eq!(code, 0, "{err}");
    assert_ne!(
        weight_bits(&out.join("best.safetensors")),
        weight_bits(&runs[0].join("best.safetensors"))
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run directory is one process's: a second `train` into a directory that another process
/// holds is refused (the test holds the lock as a running training would), and what a killed
/// write left behind is removed when the directory is taken.
#[test]
fn a_run_directory_held_by_another_process_is_refused() {
    let dir = scratch("lock");
    let config = config_file(&dir, "");
    let out = dir.join("run");
    std::fs::create_dir_all(&out).unwrap();
    let held = nn::fs::DirLock::acquire(&out).unwrap();
    let (code, _, err) = run(&mut train_cmd(&config, &out));
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("in use by another process"), "{err}");
    assert!(
        !out.join("config.toml").exists(),
        "nothing written while held"
    );
    drop(held);
    let stale = out.join(".last.safetensors.tmp.4242");
    std::fs::write(&stale, b"half a checkpoint").unwrap();
    let (code, _, err) = run(&mut train_cmd(&config, &out));
    assert_eq!(code, 0, "{err}");
    assert!(!stale.exists(), "a killed write's temporary is removed");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--resume` continues the run whose directory it is: a `last.safetensors` copied in from
/// another run (another K) is refused, naming the file that disagrees, and nothing changes.
#[test]
fn resume_refuses_a_checkpoint_from_another_run() {
    let dir = scratch("foreign");
    let config = config_file(&dir, "");
    let (a, b) = (dir.join("a"), dir.join("b"));
    assert_eq!(run(&mut train_cmd(&config, &a)).0, 0);
    assert_eq!(run(train_cmd(&config, &b).args(["--k", "2"])).0, 0);
    std::fs::copy(b.join("last.safetensors"), a.join("last.safetensors")).unwrap();
    let before = std::fs::read(a.join("config.toml")).unwrap();
    let (code, _, err) = run(bin()
        .args(["train", "--quiet", "--resume", "--out"])
        .arg(&a));
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("is not of the run") && err.contains("model.k: 3 ≠ 2"),
        "{err}"
    );
    assert_eq!(std::fs::read(a.join("config.toml")).unwrap(), before);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A standard output that cannot be written (here `/dev/full`) is reported as the command's
/// error with a non-zero exit, not a panic.
#[cfg(target_os = "linux")]
#[test]
fn eval_reports_a_full_standard_output() {
    let dir = scratch("full");
    let config = config_file(&dir, "");
    let out = dir.join("run");
    assert_eq!(run(&mut train_cmd(&config, &out)).0, 0);
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .unwrap();
    let (code, _, err) = run(bin()
        .args(["eval", "--run"])
        .arg(&out)
        .stdout(Stdio::from(full)));
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("standard output") && !err.contains("panicked"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
