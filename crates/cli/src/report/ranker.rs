//! Tables (c), (c′) and (c″) of the results document: what the ranker knows, per split, for
//! the full model at K=6 (over its seeds) and K=20, and for the best-of-6 model.

use std::fmt::Write as _;

use super::{Group, mean_sd};

/// Per split, over the runs named `variants` (a model's seeds): how often the most probable
/// mode is the best, the mean `−ln π` of the best mode against a uniform ranker's `ln K`, and
/// how often the most probable mode is the one mode index chosen most often (100%: a constant
/// choice). `title` heads the table (`### {title} What the ranker knows ({model} K=…, …)`);
/// nothing is written when no split has such a run.
pub(super) fn ranker_table(
    doc: &mut String,
    groups: &[(&str, Group)],
    variants: &[&str],
    title: &str,
    model: &str,
) {
    let rows: Vec<(&str, [f64; 4], usize, usize)> = groups
        .iter()
        .filter_map(|(split, g)| {
            let runs: Vec<_> = variants.iter().filter_map(|s| g.runs.get(*s)).collect();
            let k = runs.first()?.metrics.k;
            let mean = |f: fn(&trajdata::metrics::Metrics) -> f64| {
                mean_sd(&runs.iter().map(|r| f(&r.metrics)).collect::<Vec<_>>()).0
            };
            Some((
                *split,
                [
                    mean(|m| m.top1_hit_rate),
                    mean(|m| m.ranker_nll),
                    mean(|m| m.top1_mode_share),
                    mean(|m| m.best_fixed_hit_rate),
                ],
                k,
                runs.len(),
            ))
        })
        .collect();
    let Some(&(_, _, k, seeds)) = rows.first() else {
        return;
    };
    let over = if seeds == 1 {
        "one run".to_string()
    } else {
        format!("mean over {seeds} seeds")
    };
    let _ = writeln!(
        doc,
        "### {title} What the ranker knows ({model} K={k}, {over}, test part)\n"
    );
    let _ = writeln!(
        doc,
        "| split | most probable mode is the best | the best fixed mode index is the best | −ln π of the best mode (uniform: ln {k} = {:.3}) | targets whose most probable mode is the most chosen index |",
        (k as f64).ln()
    );
    let _ = writeln!(doc, "|---|---|---|---|---|");
    for (split, [hit, nll, share, fixed], _, _) in &rows {
        let _ = writeln!(
            doc,
            "| {split} | {:.1}% | {:.1}% | {nll:.3} | {:.1}% |",
            100.0 * hit,
            100.0 * fixed,
            100.0 * share
        );
    }
    let _ = writeln!(
        doc,
        "\nA uniform guess finds the best mode for {:.1}% of targets; the second column is what \
         the best constant choice of one mode index finds, what a ranker that reads the scene \
         must beat (the first column above the second). Where the last column is 100% the \
         ranker chose the same mode index for every target: top-1 is then that one mode's \
         error, whatever the scene.\n",
        100.0 / k as f64
    );
}
