//! Figures copied from the paper, never re-measured: its claims for RankFormer and the
//! published single-prediction models its table (a) sets beside them.

use std::fmt::Write as _;

use trajdata::eth_ucy::SPLITS;

/// The paper's claims (Table "ablation_pedestrian"): per split, (top-1 K=1 w/o spa, top-1
/// K=6 w/o spa, top-1 K=6 full, min6 K=6 w/o spa, min6 K=6 full), ADE/FDE.
pub(super) const PAPER: [(&str, [[f64; 2]; 5]); 5] = [
    (
        "eth",
        [
            [1.00, 1.64],
            [0.25, 0.44],
            [0.27, 0.55],
            [0.16, 0.25],
            [0.15, 0.22],
        ],
    ),
    (
        "hotel",
        [
            [0.55, 0.59],
            [1.00, 1.10],
            [0.10, 0.17],
            [0.22, 0.26],
            [0.07, 0.11],
        ],
    ),
    (
        "univ",
        [
            [0.48, 0.94],
            [0.40, 0.80],
            [0.41, 0.86],
            [0.23, 0.42],
            [0.21, 0.39],
        ],
    ),
    (
        "zara1",
        [
            [0.39, 0.76],
            [0.56, 0.80],
            [0.26, 0.55],
            [0.16, 0.29],
            [0.14, 0.26],
        ],
    ),
    (
        "zara2",
        [
            [0.30, 0.59],
            [0.27, 0.54],
            [0.22, 0.46],
            [0.17, 0.30],
            [0.11, 0.21],
        ],
    ),
];

/// The published single-prediction (K=1) models of the paper's table (a), per split in the
/// order of [`SPLITS`], ADE/FDE, as the paper copies them from their papers.
const PUBLISHED_K1: [(&str, [[f64; 2]; 5]); 3] = [
    (
        "LSTM",
        [
            [1.09, 2.41],
            [0.86, 1.91],
            [0.61, 1.31],
            [0.41, 0.88],
            [0.52, 1.11],
        ],
    ),
    (
        "S-LSTM",
        [
            [1.09, 2.35],
            [0.79, 1.76],
            [0.67, 1.40],
            [0.47, 1.00],
            [0.56, 1.17],
        ],
    ),
    (
        "Trajectron++",
        [
            [0.71, 1.66],
            [0.22, 0.46],
            [0.44, 1.17],
            [0.30, 0.79],
            [0.23, 0.59],
        ],
    ),
];

/// Writes the published K=1 models beside our full model's top-1 (`ours`: per split, the
/// seed-mean top-1 ADE/FDE), with five-split averages when all five splits are present.
pub(super) fn published_k1_table(doc: &mut String, ours: &[(&str, [f64; 2])]) {
    let _ = writeln!(
        doc,
        "### (a′) one prediction per agent: published models (copied from the paper's table (a), \
         not re-measured; their papers' own protocols) beside our full model's top-1\n"
    );
    let _ = writeln!(
        doc,
        "| split | LSTM | S-LSTM | Trajectron++ | ours K=6 full, top-1 |"
    );
    let _ = writeln!(doc, "|---|---|---|---|---|");
    let mut sums = [[0.0f64; 2]; 4];
    let mut complete = 0;
    for (i, split) in SPLITS.iter().enumerate() {
        let Some(&(_, mine)) = ours.iter().find(|o| o.0 == *split) else {
            continue;
        };
        complete += 1;
        let mut row = format!("| {split} |");
        for (j, (_, figures)) in PUBLISHED_K1.iter().enumerate() {
            let v = figures[i];
            let _ = write!(row, " {:.2}/{:.2} |", v[0], v[1]);
            sums[j][0] += v[0];
            sums[j][1] += v[1];
        }
        let _ = write!(row, " {:.2}/{:.2} |", mine[0], mine[1]);
        sums[3][0] += mine[0];
        sums[3][1] += mine[1];
        let _ = writeln!(doc, "{row}");
    }
    if complete == SPLITS.len() {
        let n = complete as f64;
        let cells: Vec<String> = sums
            .iter()
            .map(|s| format!("{:.2}/{:.2}", s[0] / n, s[1] / n))
            .collect();
        let _ = writeln!(doc, "| **average** | {} |", cells.join(" | "));
    }
    let _ = writeln!(
        doc,
        "\nTrajectron++'s published ETH/UCY figures were made with velocities and accelerations from \
         `np.gradient`, central differences that read the two frames after the last observed one \
         (StanfordASL/Trajectron-plus-plus issues #40 and #53): the leak `design/protocol.md` \
         forbids. LSTM and S-LSTM are Social-GAN's runs of those models.\n"
    );
}
