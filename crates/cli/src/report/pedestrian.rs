//! The ETH/UCY tables of the results document: top-1 and min-over-K per split, ours (the
//! full model, its ablation, the paper's model, the own-states MLP) beside CV, linear
//! extrapolation and the paper's claims; once on the test part, once on validation.

use std::fmt::Write as _;

use trajdata::metrics::Metrics;

use super::published::{PAPER, published_k1_table};
use super::{Group, RunResult, SEEDS, mean_sd, pair};

/// Which part a table reports.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(super) enum Part {
    /// The held-out scene (what the paper and the published models report).
    Test,
    /// The training scenes' held-out frames (what every choice was made on).
    Val,
}

impl Part {
    fn metrics(self, r: &RunResult) -> Option<&Metrics> {
        match self {
            Part::Test => Some(&r.metrics),
            Part::Val => r.val.as_ref(),
        }
    }

    fn baselines(self, g: &Group) -> Option<(&Metrics, &Metrics)> {
        match self {
            Part::Test => Some((&g.cv, &g.linear)),
            Part::Val => g.val_baselines.as_ref().map(|(c, l)| (c, l)),
        }
    }
}

/// `top-1` or `min` ADE/FDE of a variant on `part`, `None` when absent.
fn cell(g: &Group, variant: &str, min: bool, part: Part) -> Option<[f64; 2]> {
    let m = part.metrics(g.runs.get(variant)?)?;
    Some(if min {
        [m.min_ade, m.min_fde]
    } else {
        [m.top1_ade, m.top1_fde]
    })
}

type SeedCell = Option<([f64; 2], [f64; 2], usize)>;

/// Mean and standard deviation over the full model's seeds.
fn seeds_cell(g: &Group, min: bool, part: Part) -> SeedCell {
    let vals: Vec<[f64; 2]> = SEEDS.iter().filter_map(|s| cell(g, s, min, part)).collect();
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

fn show_seeds(v: SeedCell) -> String {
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

/// One table: a header, a row per split (`row` gives its cells), the average row.
fn table(
    doc: &mut String,
    header: &[&str],
    groups: &[(&str, Group)],
    mut row: impl FnMut(&str, &Group) -> Vec<(Option<[f64; 2]>, String)>,
) -> Averager {
    let _ = writeln!(doc, "| split | {} |", header.join(" | "));
    let _ = writeln!(doc, "|---|{}", "---|".repeat(header.len()));
    let mut avg = Averager(Vec::new());
    for (split, g) in groups {
        let cells = row(split, g);
        for (i, (v, _)) in cells.iter().enumerate() {
            avg.add(i, *v);
        }
        let shown: Vec<&str> = cells.iter().map(|c| c.1.as_str()).collect();
        let _ = writeln!(doc, "| {split} | {} |", shown.join(" | "));
    }
    let avgs: Vec<String> = (0..header.len())
        .map(|i| avg.get(i, groups.len()))
        .collect();
    let _ = writeln!(doc, "| **average** | {} |\n", avgs.join(" | "));
    avg
}

fn plain(v: Option<[f64; 2]>) -> (Option<[f64; 2]>, String) {
    (v, show(v))
}

fn seeded(v: SeedCell) -> (Option<[f64; 2]>, String) {
    (v.map(|f| f.0), show_seeds(v))
}

/// Tables (a) top-1 and (b) min-over-K of `part` (the paper's claims and the published
/// single-prediction models beside the test part only).
pub(super) fn pedestrian_tables(doc: &mut String, groups: &[(&str, Group)], part: Part) {
    let first = &groups[0].1;
    let test = part == Part::Test;
    let (title, tag) = if test {
        ("test part", "")
    } else {
        (
            "validation part: the training scenes' held-out frames, what every choice was made on; \
             figures of each run's selected epoch as training recorded them",
            "val ",
        )
    };
    let _ = writeln!(
        doc,
        "## ETH/UCY, leave-one-out (protocol `{}`: 8 observed + 12 predicted frames at 0.4 s, \
         targets present in all 20 frames, windows with ≥ 2 targets; metres; {title}; K ≤ 6 \
         runs selected on validation top-1 ADE, the best-of-6 model and K=20 runs on \
         validation minADE)\n",
        first.protocol
    );
    let _ = writeln!(
        doc,
        "### ({tag}a) top-1 ADE/FDE (the mode with the highest probability)\n"
    );
    let mut header = vec![
        "CV",
        "linear",
        "own-states MLP K=1",
        "ours K=1 w/o inter.",
        "ours K=6 w/o inter.",
        "ours K=6 full (mean ± sd over seeds)",
        "paper's model K=6 (ours)",
    ];
    if test {
        header.extend(["paper K=1 w/o spa.", "paper K=6 w/o spa.", "paper K=6 full"]);
    }
    let mut below_cv = (0, 0);
    let avg = table(doc, &header, groups, |split, g| {
        let base = part.baselines(g);
        let cv = base.map(|b| [b.0.top1_ade, b.0.top1_fde]);
        let lin = base.map(|b| [b.1.top1_ade, b.1.top1_fde]);
        let full = seeds_cell(g, false, part);
        if let (Some(c), Some(f)) = (cv, full) {
            below_cv.1 += 1;
            if f.0[0] < c[0] && f.0[1] < c[1] {
                below_cv.0 += 1;
            }
        }
        let mut cells = vec![
            plain(cv),
            plain(lin),
            plain(cell(g, "mlp-k1", false, part)),
            plain(cell(g, "k1-nospatial", false, part)),
            plain(cell(g, "k6-nospatial", false, part)),
            seeded(full),
            plain(cell(g, "paper-k6", false, part)),
        ];
        if test {
            let paper = PAPER.iter().find(|p| p.0 == split).map(|p| p.1);
            cells.extend((0..3).map(|i| plain(paper.map(|p| p[i]))));
        }
        cells
    });
    if let (Some(cv), Some(full)) = (avg.mean(0), avg.mean(5)) {
        let _ = writeln!(
            doc,
            "Full model K=6, top-1, five-split average against constant velocity: ADE {:+.1}%, \
             FDE {:+.1}%; below CV on both ADE and FDE on {} of {} splits.\n",
            100.0 * (full[0] / cv[0] - 1.0),
            100.0 * (full[1] / cv[1] - 1.0),
            below_cv.0,
            below_cv.1
        );
    }
    if test {
        let ours: Vec<(&str, [f64; 2])> = groups
            .iter()
            .filter_map(|(split, g)| Some((*split, seeds_cell(g, false, part)?.0)))
            .collect();
        if !ours.is_empty() {
            published_k1_table(doc, &ours);
        }
    }
    let _ = writeln!(
        doc,
        "### ({tag}b) min-over-K ADE/FDE (per agent: each agent's best mode)\n"
    );
    let mut header = vec![
        "own-states MLP K=6",
        "own-states MLP K=20",
        "ours K=6 w/o inter.",
        "ours K=6 full (mean ± sd over seeds)",
        "ours K=6, best-of-6 model (the K=20 recipe at K=6)",
        "ours K=20 full (speed residuals, per-mode heads, neighbour dropout, speed augmentation, endpoint term, residual dropout)",
        "paper's model K=6 (ours)",
    ];
    if test {
        header.extend(["paper K=6 w/o spa.", "paper K=6 full"]);
    }
    header.push("joint min₆ (full, seed 0)");
    let avg = table(doc, &header, groups, |split, g| {
        let mut cells = vec![
            plain(cell(g, "mlp-k6", true, part)),
            plain(cell(g, "mlp-k20", true, part)),
            plain(cell(g, "k6-nospatial", true, part)),
            seeded(seeds_cell(g, true, part)),
            plain(cell(g, "k6-min", true, part)),
            plain(cell(g, "k20", true, part)),
            plain(cell(g, "paper-k6", true, part)),
        ];
        if test {
            let paper = PAPER.iter().find(|p| p.0 == split).map(|p| p.1);
            cells.extend((3..5).map(|i| plain(paper.map(|p| p[i]))));
        }
        let joint = g
            .runs
            .get("k6-seed0")
            .and_then(|r| part.metrics(r))
            .map(|m| [m.joint_min_ade, m.joint_min_fde]);
        cells.push(plain(joint));
        cells
    });
    if test && let (Some(full), Some(k20)) = (avg.mean(3), avg.mean(5)) {
        let best_of_6 = avg
            .mean(4)
            .map(|m| format!(", the best-of-6 model's {}", pair(m[0], m[1])))
            .unwrap_or_default();
        let _ = writeln!(
            doc,
            "Five-split averages: full model min₆ {}{best_of_6}, min₂₀ {}. Leak-free published \
             best-of-20 (their papers): SingularTrajectory 0.21/0.32, EigenTrajectory 0.21/0.34, \
             AgentFormer 0.23/0.39; Social-STGCNN 0.44/0.75.\n",
            pair(full[0], full[1]),
            pair(k20[0], k20[1]),
        );
    }
}
