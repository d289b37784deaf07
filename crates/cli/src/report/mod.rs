//! `rankformer report`: evaluates a tree of runs made by `scripts/reproduce.sh` and writes
//! the results document (the paper's pedestrian and vehicle tables, ours beside the paper's
//! claims, every figure labelled with protocol, K, epochs, seeds, wall time and memory).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use clap::Args;
use trajdata::baseline::{Baseline, evaluate as baseline_eval};
use trajdata::eth_ucy::{Part, SPLITS};
use trajdata::metrics::Metrics;

use crate::figures::curves::read_metrics;
use trajdata::spec::DataSpec;

mod pedestrian;
mod published;
mod ranker;
mod recipes;
mod records;

use pedestrian::pedestrian_tables;

/// Options of `rankformer report`.
#[derive(Args)]
pub struct ReportArgs {
    /// The run tree: `<runs>/<group>/<variant>/` (groups: the five ETH/UCY splits, `sim`,
    /// `vtp`; variants as `scripts/reproduce.sh` names them).
    #[arg(long)]
    runs: PathBuf,
    /// The Markdown file to write (atomically).
    #[arg(long)]
    out: PathBuf,
    /// The command line that made the runs, quoted in the document.
    #[arg(long, default_value = "scripts/reproduce.sh")]
    command: String,
    /// The same figures as a JSON list of records, one per run and part (written
    /// atomically).
    #[arg(long)]
    json: Option<PathBuf>,
    /// A hand-written Markdown file appended after the tables (what was tried, and why);
    /// its figures are not made by the command, and the document says so.
    #[arg(long)]
    notes: Option<PathBuf>,
}

/// One evaluated run.
struct RunResult {
    /// Test-part metrics (validation for a data set without a test part, see `part`).
    metrics: Metrics,
    /// The validation metrics of the checkpoint, as training recorded them when it was
    /// selected.
    val: Option<Metrics>,
    /// Lane changes against the top-1 choice (vehicle groups only).
    lateral: Option<rankformer::manoeuvre::LateralAgreement>,
    part: &'static str,
    epochs: usize,
    best_epoch: Option<usize>,
    steps: u64,
    seconds: f64,
    peak_mib: Option<f64>,
    threads: u64,
    seed: u64,
    /// The run's `[model]` and `[train]` settings, `section.key` → value.
    recipe: recipes::Settings,
}

/// A group's runs by variant, with the baselines on the same windows.
struct Group {
    runs: BTreeMap<String, RunResult>,
    cv: Metrics,
    linear: Metrics,
    /// CV and linear on the validation part (where there is one beside the test part).
    val_baselines: Option<(Metrics, Metrics)>,
    protocol: String,
}

/// The full model's seeds as the script names them.
const SEEDS: [&str; 3] = ["k6-seed0", "k6-seed1", "k6-seed2"];

fn evaluate_run(
    dir: &Path,
    lane_change: Option<f64>,
) -> Result<(RunResult, DataSpec, Vec<trajdata::window::Window>), String> {
    let best = rankformer::train::RunDir::new(dir).best();
    let m = crate::model_data::load(&best, &DataSpec::default(), true)?;
    // The vtp_tl sample has no test part: its validation part is reported, labelled.
    let (windows, part) = match m.data.windows(Part::Test) {
        Ok(w) => (w, "test"),
        Err(_) => (m.data.windows(Part::Val)?, "val"),
    };
    m.check_memory(&windows)?;
    let metrics = m.evaluate(&windows);
    let lateral = lane_change.map(|threshold| {
        let predictions = rankformer::predict::predict_windows(
            &m.loaded.model,
            &m.loaded.store,
            &windows,
            &m.scene,
            m.loaded.config.train.eval_batch_scenes,
            rankformer::Decode::Targets,
        );
        rankformer::manoeuvre::lateral_agreement(&predictions, threshold)
    });
    let val = m
        .loaded
        .metadata
        .get("rankformer.val")
        .and_then(|v| serde_json::from_str(v).ok());
    let rows = read_metrics(&dir.join("metrics.csv"))?;
    let column = match m.loaded.config.train.select {
        rankformer::train::Selection::Top1Ade => "val_top1_ade",
        rankformer::train::Selection::MinAde => "val_min_ade",
    };
    let best_epoch = rows
        .iter()
        .filter_map(|r| {
            let ade = r.values.iter().find(|v| v.0 == column)?.1;
            Some((r.epoch as usize, ade))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|b| b.0);
    let res: serde_json::Value = std::fs::read_to_string(dir.join("resources.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    Ok((
        RunResult {
            metrics,
            val,
            lateral,
            part,
            epochs: rows.len(),
            best_epoch,
            steps: res["steps"].as_u64().unwrap_or(0),
            seconds: res["seconds"].as_f64().unwrap_or(f64::NAN),
            peak_mib: res["peak_rss_mib"].as_f64(),
            threads: res["threads"].as_u64().unwrap_or(0),
            seed: m.loaded.config.train.seed,
            recipe: recipes::settings(&m.loaded.config),
        },
        m.data,
        windows,
    ))
}

/// Half the simulator's lane width (3.5 m): a vehicle whose future ends farther than this to
/// the side has changed lanes.
const SIM_LANE_CHANGE: f64 = 1.75;

fn read_group(dir: &Path, lane_change: Option<f64>) -> Result<Option<Group>, String> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(None);
    };
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("best.safetensors").is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let mut runs = BTreeMap::new();
    let mut baselines = None;
    for name in names {
        let (run, data, windows) = evaluate_run(&dir.join(&name), lane_change)?;
        if baselines.is_none() {
            let config = data.config()?;
            let val_baselines = match (run.part, data.windows(Part::Val)) {
                ("test", Ok(val)) => Some((
                    baseline_eval(Baseline::Cv, &val, config.obs),
                    baseline_eval(Baseline::Linear, &val, config.obs),
                )),
                _ => None,
            };
            baselines = Some((
                baseline_eval(Baseline::Cv, &windows, config.obs),
                baseline_eval(Baseline::Linear, &windows, config.obs),
                config.protocol.name().to_string(),
                val_baselines,
            ));
        }
        eprintln!(
            "{}: top-1 {:.3}/{:.3}",
            dir.join(&name).display(),
            run.metrics.top1_ade,
            run.metrics.top1_fde
        );
        runs.insert(name, run);
    }
    Ok(
        baselines.map(|(cv, linear, protocol, val_baselines)| Group {
            runs,
            cv,
            linear,
            val_baselines,
            protocol,
        }),
    )
}

pub(super) fn pair(a: f64, f: f64) -> String {
    format!("{a:.2}/{f:.2}")
}

/// Mean and sample standard deviation.
pub(super) fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

/// The machine the runs trained on, as `scripts/reproduce.sh` wrote it into
/// `<runs>/machine.txt` (`lscpu`'s CPU name, family, model, CPU count and SIMD): `None` if
/// the file is absent.
fn machine(runs: &Path) -> Result<Option<String>, String> {
    let path = runs.join("machine.txt");
    match std::fs::read_to_string(&path) {
        Ok(text) => {
            let line = text.split_whitespace().collect::<Vec<_>>().join(" ");
            if line.is_empty() || line.len() > 500 {
                return Err(format!(
                    "{}: expected one line describing the CPU, found {} characters",
                    path.display(),
                    line.len()
                ));
            }
            Ok(Some(line))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(format!("{}: {e}", path.display())),
    }
}

fn training_table(doc: &mut String, groups: &[(&str, Group)], machine: Option<&str>) {
    let _ = writeln!(doc, "### Training of every run\n");
    let _ = writeln!(
        doc,
        "| group | variant | K | seed | epochs | best epoch (val) | steps | wall s | peak MiB | threads | evaluated on | windows | targets |"
    );
    let _ = writeln!(doc, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut total = 0.0;
    for (name, g) in groups {
        for (variant, r) in &g.runs {
            total += if r.seconds.is_finite() {
                r.seconds
            } else {
                0.0
            };
            let _ = writeln!(
                doc,
                "| {name} | {variant} | {} | {} | {} | {} | {} | {:.0} | {} | {} | {} | {} | {} |",
                r.metrics.k,
                r.seed,
                r.epochs,
                r.best_epoch.map_or("—".into(), |e| e.to_string()),
                r.steps,
                r.seconds,
                r.peak_mib.map_or("—".into(), |m| format!("{m:.0}")),
                r.threads,
                r.part,
                r.metrics.windows,
                r.metrics.targets
            );
        }
    }
    let _ = writeln!(
        doc,
        "\nSum of the training wall times above: {:.1} min.\n",
        total / 60.0
    );
    if let Some(m) = machine {
        let _ = writeln!(doc, "Machine of the runs (`machine.txt`): {m}.\n");
    }
}

fn vehicle_table(doc: &mut String, title: &str, g: &Group) {
    let _ = writeln!(doc, "{title}\n");
    let _ = writeln!(doc, "| model | spatial int. | K | selection | ADE | FDE |");
    let _ = writeln!(doc, "|---|---|---|---|---|---|");
    let _ = writeln!(
        doc,
        "| CV | — | 1 | — | {:.2} | {:.2} |",
        g.cv.top1_ade, g.cv.top1_fde
    );
    let _ = writeln!(
        doc,
        "| linear | — | 1 | — | {:.2} | {:.2} |",
        g.linear.top1_ade, g.linear.top1_fde
    );
    // The paper's order: without spatial interactions first, then by K.
    let mut order: Vec<(&String, &RunResult)> = g.runs.iter().collect();
    order.sort_by_key(|(v, r)| (!v.contains("nospatial"), r.metrics.k));
    for (variant, r) in order {
        let spatial = if variant.contains("nospatial") {
            "no"
        } else {
            "yes"
        };
        let m = &r.metrics;
        if m.k == 1 {
            let _ = writeln!(
                doc,
                "| ours | {spatial} | 1 | single mode | {:.2} | {:.2} |",
                m.top1_ade, m.top1_fde
            );
        } else {
            let _ = writeln!(
                doc,
                "| ours | {spatial} | {} | top-1 | {:.2} | {:.2} |",
                m.k, m.top1_ade, m.top1_fde
            );
            let _ = writeln!(
                doc,
                "| ours | {spatial} | {} | oracle (min@K) | {:.2} | {:.2} |",
                m.k, m.min_ade, m.min_fde
            );
        }
    }
    let _ = writeln!(doc);
    spatial_effect(doc, g);
    lane_changes(doc, g);
}

/// For each multimodal run with lane-change counts: how often its top-1 choice changes lane
/// when the vehicle does, and when it does not.
fn lane_changes(doc: &mut String, g: &Group) {
    let lines: Vec<String> = g
        .runs
        .iter()
        .filter(|(_, r)| r.metrics.k > 1)
        .filter_map(|(variant, r)| {
            let a = r.lateral?;
            Some(format!(
                "`{variant}`: the top-1 mode changes lane for {:.1}% of the {} targets that do \
                 and for {:.1}% of the {} that keep their lane",
                100.0 * a.change_recall(),
                a.changes,
                100.0 * a.false_change_rate(),
                a.keeps
            ))
        })
        .collect();
    if !lines.is_empty() {
        let _ = writeln!(
            doc,
            "Does the top-1 choice follow the manoeuvre? A lane change is a future that ends more \
             than {SIM_LANE_CHANGE} m (half a lane) to the side of the last observed position. {}.\n",
            lines.join("; ")
        );
    }
}

/// For each K run both with and without spatial interactions: the top-1 change that
/// switching them on makes.
fn spatial_effect(doc: &mut String, g: &Group) {
    let mut lines = Vec::new();
    for (variant, on) in &g.runs {
        if variant.contains("nospatial") {
            continue;
        }
        let Some(off) = g.runs.get(&format!("{variant}-nospatial")) else {
            continue;
        };
        let (a, b) = (&on.metrics, &off.metrics);
        let change = |x: f64, y: f64| 100.0 * (x / y - 1.0);
        lines.push(format!(
            "K={}: top-1 ADE {:.3} with against {:.3} without ({:+.1}%), FDE {:.3} against {:.3} ({:+.1}%)",
            a.k,
            a.top1_ade,
            b.top1_ade,
            change(a.top1_ade, b.top1_ade),
            a.top1_fde,
            b.top1_fde,
            change(a.top1_fde, b.top1_fde)
        ));
    }
    if !lines.is_empty() {
        let _ = writeln!(
            doc,
            "Spatial interactions on against off: {}.\n",
            lines.join("; ")
        );
    }
}

/// Runs `rankformer report`.
pub fn run(args: &ReportArgs) -> Result<(), String> {
    let mut groups = Vec::new();
    for split in SPLITS {
        if let Some(g) = read_group(&args.runs.join(split), None)? {
            groups.push((split, g));
        }
    }
    let sim = read_group(&args.runs.join("sim"), Some(SIM_LANE_CHANGE))?;
    let vtp = read_group(&args.runs.join("vtp"), None)?;
    if groups.is_empty() && sim.is_none() && vtp.is_none() {
        return Err(format!(
            "{}: no finished run (no <group>/<variant>/best.safetensors)",
            args.runs.display()
        ));
    }
    let mut doc = String::new();
    let _ = writeln!(doc, "# Results\n");
    let _ = writeln!(
        doc,
        "Made by `{}` and written by `rankformer report --runs {}`; do not edit by hand. \
         Every number is ours unless a column says *paper* (the claims of \
         `rankformer.tex`, copied, never re-measured). Runs use the thread count in the \
         training table; the same seed and thread count give the same numbers. What was tried \
         to get here, and what limits the model: {}\n",
        args.command,
        args.runs.display(),
        if args.notes.is_some() {
            "the notes at the end, and [`training.md`](training.md)."
        } else {
            "[`training.md`](training.md)."
        }
    );
    if !groups.is_empty() {
        pedestrian_tables(&mut doc, &groups, pedestrian::Part::Test);
        recipes::per_split_recipes(&mut doc, &groups);
        ranker::ranker_table(&mut doc, &groups, &SEEDS, "(c)", "full model");
        ranker::ranker_table(&mut doc, &groups, &["k20"], "(c′)", "full model");
        ranker::ranker_table(
            &mut doc,
            &groups,
            &["k6-min"],
            "(c″)",
            "best-of-6 model, the K=20 recipe at",
        );
        pedestrian_tables(&mut doc, &groups, pedestrian::Part::Val);
    }
    let mut all: Vec<(&str, Group)> = groups;
    if let Some(g) = sim {
        vehicle_table(
            &mut doc,
            "## Vehicles: the built-in merge-zone simulator (5 s observed, 5 s predicted at 0.5 s a step; strict chunks; metres; test part)",
            &g,
        );
        all.push(("sim", g));
    }
    if let Some(g) = vtp {
        let part = g.runs.values().next().map_or("val", |r| r.part);
        vehicle_table(
            &mut doc,
            &format!(
                "## Vehicles: the real vtp_tl drone sample (pixels; 8 + 12 frames, frame rate not stated; \
                 trained on `train/`, selected and reported on `{part}/`, the sample has no test part)"
            ),
            &g,
        );
        all.push(("vtp", g));
    }
    training_table(&mut doc, &all, machine(&args.runs)?.as_deref());
    if let Some(json) = &args.json {
        records::write(json, &all)?;
    }
    if let Some(notes) = &args.notes {
        let text = std::fs::read_to_string(notes)
            .map_err(|e| format!("{} (--notes): {e}", notes.display()))?;
        let _ = writeln!(
            doc,
            "---\n\n*Below: `{}`, written by hand (probes and their figures, not remade by the command).*\n",
            notes.display()
        );
        doc.push_str(text.trim_end());
        doc.push('\n');
    }
    nn::fs::atomic_write(&args.out, doc.as_bytes())
        .map_err(|e| format!("{}: {e}", args.out.display()))?;
    eprintln!("→ {}", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_machine_line_is_read_checked_or_absent() {
        let dir = std::env::temp_dir().join(format!("rf-report-machine-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(machine(&dir).unwrap(), None);
        std::fs::write(dir.join("machine.txt"), "AMD EPYC\n(family 25, model 1)\n").unwrap();
        assert_eq!(
            machine(&dir).unwrap().as_deref(),
            Some("AMD EPYC (family 25, model 1)")
        );
        std::fs::write(dir.join("machine.txt"), "x".repeat(501)).unwrap();
        let err = machine(&dir).unwrap_err();
        assert!(err.contains("machine.txt") && err.contains("501"), "{err}");
        std::fs::write(dir.join("machine.txt"), " \n").unwrap();
        assert!(machine(&dir).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
