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

use crate::data_args::DataArgs;
use crate::figures::curves::read_metrics;

mod published;
mod ranker;

use published::{PAPER, published_k1_table};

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
    /// A hand-written Markdown file appended after the tables (what was tried, and why);
    /// its figures are not made by the command, and the document says so.
    #[arg(long)]
    notes: Option<PathBuf>,
}

/// One evaluated run.
struct RunResult {
    metrics: Metrics,
    part: &'static str,
    epochs: usize,
    best_epoch: Option<usize>,
    steps: u64,
    seconds: f64,
    peak_mib: Option<f64>,
    threads: u64,
    seed: u64,
}

/// A group's runs by variant, with the baselines on the same windows.
struct Group {
    runs: BTreeMap<String, RunResult>,
    cv: Metrics,
    linear: Metrics,
    protocol: String,
}

/// The full model's seeds as the script names them.
const SEEDS: [&str; 3] = ["k6-seed0", "k6-seed1", "k6-seed2"];

fn evaluate_run(
    dir: &Path,
) -> Result<(RunResult, DataArgs, Vec<trajdata::window::Window>), String> {
    let best = rankformer::train::RunDir::new(dir).best();
    let m = crate::model_data::load(&best, &DataArgs::unset(), true)?;
    // The vtp_tl sample has no test part: its validation part is reported, labelled.
    let (windows, part) = match m.data.windows(Part::Test) {
        Ok(w) => (w, "test"),
        Err(_) => (m.data.windows(Part::Val)?, "val"),
    };
    let metrics = m.evaluate(&windows);
    let rows = read_metrics(&dir.join("metrics.csv"))?;
    let best_epoch = rows
        .iter()
        .filter_map(|r| {
            let ade = r.values.iter().find(|v| v.0 == "val_top1_ade")?.1;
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
            part,
            epochs: rows.len(),
            best_epoch,
            steps: res["steps"].as_u64().unwrap_or(0),
            seconds: res["seconds"].as_f64().unwrap_or(f64::NAN),
            peak_mib: res["peak_rss_mib"].as_f64(),
            threads: res["threads"].as_u64().unwrap_or(0),
            seed: m.loaded.config.train.seed,
        },
        m.data,
        windows,
    ))
}

fn read_group(dir: &Path) -> Result<Option<Group>, String> {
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
        let (run, data, windows) = evaluate_run(&dir.join(&name))?;
        if baselines.is_none() {
            let config = data.config()?;
            baselines = Some((
                baseline_eval(Baseline::Cv, &windows, config.obs),
                baseline_eval(Baseline::Linear, &windows, config.obs),
                config.protocol.name().to_string(),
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
    Ok(baselines.map(|(cv, linear, protocol)| Group {
        runs,
        cv,
        linear,
        protocol,
    }))
}

fn pair(a: f64, f: f64) -> String {
    format!("{a:.2}/{f:.2}")
}

/// Mean and sample standard deviation.
fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

/// `top-1` or `min` ADE/FDE of a variant, "—" when absent.
fn cell(g: &Group, variant: &str, min: bool) -> Option<[f64; 2]> {
    g.runs.get(variant).map(|r| {
        let m = &r.metrics;
        if min {
            [m.min_ade, m.min_fde]
        } else {
            [m.top1_ade, m.top1_fde]
        }
    })
}

fn seeds_cell(g: &Group, min: bool) -> Option<([f64; 2], [f64; 2], usize)> {
    let vals: Vec<[f64; 2]> = SEEDS.iter().filter_map(|s| cell(g, s, min)).collect();
    if vals.is_empty() {
        return None;
    }
    let (a, sa) = mean_sd(&vals.iter().map(|v| v[0]).collect::<Vec<_>>());
    let (f, sf) = mean_sd(&vals.iter().map(|v| v[1]).collect::<Vec<_>>());
    Some(([a, f], [sa, sf], vals.len()))
}

fn show(v: Option<[f64; 2]>) -> String {
    v.map_or("—".into(), |v| pair(v[0], v[1]))
}

fn show_seeds(v: Option<([f64; 2], [f64; 2], usize)>) -> String {
    v.map_or("—".into(), |(m, s, n)| {
        format!("{} ± {:.2}/{:.2} (n={n})", pair(m[0], m[1]), s[0], s[1])
    })
}

/// Column averages over the splits that have every column's value.
struct Averager(Vec<Vec<[f64; 2]>>);

impl Averager {
    fn add(&mut self, col: usize, v: Option<[f64; 2]>) {
        if let Some(v) = v {
            while self.0.len() <= col {
                self.0.push(Vec::new());
            }
            self.0[col].push(v);
        }
    }
    fn get(&self, col: usize, splits: usize) -> String {
        match self.0.get(col) {
            Some(v) if v.len() == splits => {
                let n = v.len() as f64;
                pair(
                    v.iter().map(|x| x[0]).sum::<f64>() / n,
                    v.iter().map(|x| x[1]).sum::<f64>() / n,
                )
            }
            Some(v) if !v.is_empty() => format!("({} of {splits} splits)", v.len()),
            _ => "—".into(),
        }
    }
    fn mean(&self, col: usize) -> Option<[f64; 2]> {
        let v = self.0.get(col)?;
        let n = v.len() as f64;
        (!v.is_empty()).then(|| {
            [
                v.iter().map(|x| x[0]).sum::<f64>() / n,
                v.iter().map(|x| x[1]).sum::<f64>() / n,
            ]
        })
    }
}

fn pedestrian_tables(doc: &mut String, groups: &[(&str, Group)]) {
    let n = groups.len();
    let first = &groups[0].1;
    let k20 = groups.iter().any(|g| g.1.runs.contains_key("k20"));
    let _ = writeln!(
        doc,
        "## ETH/UCY, leave-one-out (protocol `{}`: 8 observed + 12 predicted frames at 0.4 s, \
         targets present in all 20 frames, windows with ≥ 2 targets; metres; test part; model \
         selected on val top-1 ADE)\n",
        first.protocol
    );
    let _ = writeln!(
        doc,
        "### (a) top-1 ADE/FDE (the mode with the highest probability)\n"
    );
    let _ = writeln!(
        doc,
        "| split | CV | linear | ours K=1 w/o spa. | ours K=6 w/o spa. | ours K=6 full (mean ± sd over seeds) | paper K=1 w/o spa. | paper K=6 w/o spa. | paper K=6 full |"
    );
    let _ = writeln!(doc, "|---|---|---|---|---|---|---|---|---|");
    let mut avg = Averager(Vec::new());
    let mut ours_top1 = Vec::new();
    for (split, g) in groups {
        let paper = PAPER.iter().find(|p| p.0 == *split).map(|p| p.1);
        let cv = Some([g.cv.top1_ade, g.cv.top1_fde]);
        let lin = Some([g.linear.top1_ade, g.linear.top1_fde]);
        let (k1, k6n) = (
            cell(g, "k1-nospatial", false),
            cell(g, "k6-nospatial", false),
        );
        let full = seeds_cell(g, false);
        if let Some(f) = full {
            ours_top1.push((*split, f.0));
        }
        let cols = [
            cv,
            lin,
            k1,
            k6n,
            full.map(|f| f.0),
            paper.map(|p| p[0]),
            paper.map(|p| p[1]),
            paper.map(|p| p[2]),
        ];
        for (i, c) in cols.iter().enumerate() {
            avg.add(i, *c);
        }
        let _ = writeln!(
            doc,
            "| {split} | {} | {} | {} | {} | {} | {} | {} | {} |",
            show(cv),
            show(lin),
            show(k1),
            show(k6n),
            show_seeds(full),
            show(cols[5]),
            show(cols[6]),
            show(cols[7])
        );
    }
    let _ = writeln!(
        doc,
        "| **average** | {} | {} | {} | {} | {} | {} | {} | {} |\n",
        avg.get(0, n),
        avg.get(1, n),
        avg.get(2, n),
        avg.get(3, n),
        avg.get(4, n),
        avg.get(5, n),
        avg.get(6, n),
        avg.get(7, n)
    );
    if let (Some(cv), Some(full)) = (avg.mean(0), avg.mean(4)) {
        let _ = writeln!(
            doc,
            "Full model K=6, top-1, five-split average against constant velocity: ADE {:+.1}%, FDE {:+.1}% \
             (the target is −30% or better).\n",
            100.0 * (full[0] / cv[0] - 1.0),
            100.0 * (full[1] / cv[1] - 1.0)
        );
    }
    if !ours_top1.is_empty() {
        published_k1_table(doc, &ours_top1);
    }
    let _ = writeln!(
        doc,
        "### (b) min-over-K ADE/FDE (per agent: each agent's best mode)\n"
    );
    let _ = writeln!(
        doc,
        "| split | ours K=6 w/o spa. | ours K=6 full (mean ± sd over seeds) | ours K=20 full | paper K=6 w/o spa. | paper K=6 full | joint min₆ (full, seed 0) |"
    );
    let _ = writeln!(doc, "|---|---|---|---|---|---|---|");
    let mut avg = Averager(Vec::new());
    for (split, g) in groups {
        let paper = PAPER.iter().find(|p| p.0 == *split).map(|p| p.1);
        let k6n = cell(g, "k6-nospatial", true);
        let full = seeds_cell(g, true);
        let k20v = cell(g, "k20", true);
        let joint = g
            .runs
            .get("k6-seed0")
            .map(|r| [r.metrics.joint_min_ade, r.metrics.joint_min_fde]);
        let cols = [
            k6n,
            full.map(|f| f.0),
            k20v,
            paper.map(|p| p[3]),
            paper.map(|p| p[4]),
            joint,
        ];
        for (i, c) in cols.iter().enumerate() {
            avg.add(i, *c);
        }
        let _ = writeln!(
            doc,
            "| {split} | {} | {} | {} | {} | {} | {} |",
            show(k6n),
            show_seeds(full),
            show(k20v),
            show(cols[3]),
            show(cols[4]),
            show(joint)
        );
    }
    let _ = writeln!(
        doc,
        "| **average** | {} | {} | {} | {} | {} | {} |\n",
        avg.get(0, n),
        avg.get(1, n),
        avg.get(2, n),
        avg.get(3, n),
        avg.get(4, n),
        avg.get(5, n)
    );
    if let Some(full) = avg.mean(1) {
        let _ = writeln!(
            doc,
            "Full model min₆ five-split average {} against Social-STGCNN's best-of-20 0.44/0.75: {}.{}\n",
            pair(full[0], full[1]),
            if full[0] < 0.44 && full[1] < 0.75 {
                "better on both"
            } else {
                "not better on both"
            },
            if k20 { "" } else { " (no K=20 runs found)" }
        );
    }
}

fn training_table(doc: &mut String, groups: &[(&str, Group)]) {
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
        if let Some(g) = read_group(&args.runs.join(split))? {
            groups.push((split, g));
        }
    }
    let sim = read_group(&args.runs.join("sim"))?;
    let vtp = read_group(&args.runs.join("vtp"))?;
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
         to get here, and why the model sits near constant velocity on top-1: {}\n",
        args.command,
        args.runs.display(),
        if args.notes.is_some() {
            "the notes at the end, and [`training.md`](training.md)."
        } else {
            "[`training.md`](training.md)."
        }
    );
    if !groups.is_empty() {
        pedestrian_tables(&mut doc, &groups);
        ranker::ranker_table(&mut doc, &groups);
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
    training_table(&mut doc, &all);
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
