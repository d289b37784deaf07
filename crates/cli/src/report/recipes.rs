//! Runs of one variant made with different settings on different ETH/UCY splits: a column
//! of the tables that mixes recipes says so, naming each setting that differs (read from
//! the checkpoints, so the note cannot drift from the runs).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use rankformer::train::RunConfig;

use super::Group;

/// A run's settings, `section.key` → value.
pub(super) type Settings = BTreeMap<String, String>;

/// A run's `[model]` and `[train]` settings as `section.key` → value (TOML text).
pub(super) fn settings(config: &RunConfig) -> Settings {
    let mut out = BTreeMap::new();
    let sections = [
        ("model", toml::Value::try_from(&config.model)),
        ("train", toml::Value::try_from(&config.train)),
    ];
    for (name, value) in sections {
        // Both sections are plain structs of scalars and enums, so serialisation does not
        // fail; were it to, the section would be missing and its settings listed as unset.
        if let Ok(toml::Value::Table(table)) = value {
            for (key, v) in table {
                out.insert(format!("{name}.{key}"), v.to_string());
            }
        }
    }
    out
}

/// A run's settings: `(split, variant, settings)`.
type Recipe<'a> = (&'a str, &'a str, &'a Settings);

/// For every variant run on several splits: the splits whose settings differ from the
/// variant's most common settings, and how (one line each).
fn differing(runs: &[Recipe<'_>]) -> Vec<String> {
    let mut variants: BTreeMap<&str, Vec<(&str, &Settings)>> = BTreeMap::new();
    for &(split, variant, recipe) in runs {
        variants.entry(variant).or_default().push((split, recipe));
    }
    let mut lines = Vec::new();
    for (variant, runs) in variants {
        // The most common recipe (ties: the one met first, in split order).
        let count = |r: &Settings| runs.iter().filter(|(_, o)| *o == r).count();
        let Some(common) = runs
            .iter()
            .enumerate()
            .max_by_key(|(i, (_, r))| (count(r), std::cmp::Reverse(*i)))
            .map(|(_, (_, r))| *r)
        else {
            continue;
        };
        for (split, recipe) in &runs {
            if *recipe == common {
                continue;
            }
            let keys: BTreeSet<&String> = recipe.keys().chain(common.keys()).collect();
            let show = |v: Option<&String>| v.map_or("unset", |s| s.as_str()).to_string();
            let changes: Vec<String> = keys
                .into_iter()
                .filter(|k| recipe.get(*k) != common.get(*k))
                .map(|k| {
                    format!(
                        "`{k} = {}` (other splits: `{}`)",
                        show(recipe.get(k)),
                        show(common.get(k))
                    )
                })
                .collect();
            lines.push(format!("`{split}/{variant}`: {}", changes.join(", ")));
        }
    }
    lines
}

/// Writes the note on per-split recipes, when there is one to write.
pub(super) fn per_split_recipes(doc: &mut String, groups: &[(&str, Group)]) {
    let runs: Vec<Recipe<'_>> = groups
        .iter()
        .flat_map(|(split, g)| {
            g.runs
                .iter()
                .map(move |(variant, run)| (*split, variant.as_str(), &run.recipe))
        })
        .collect();
    let lines = differing(&runs);
    if lines.is_empty() {
        return;
    }
    let _ = writeln!(
        doc,
        "**Per-split settings.** These runs differ from the same variant on the other splits \
         (read from their checkpoints; why: `docs/results-tried.md`):\n"
    );
    for line in lines {
        let _ = writeln!(doc, "- {line}");
    }
    doc.push('\n');
}

#[cfg(test)]
mod tests {
    use super::*;

    fn recipe(pairs: &[(&str, &str)]) -> Settings {
        pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    #[test]
    fn only_the_split_that_differs_is_named_with_each_setting() {
        let usual = recipe(&[("model.dropout", "0.1"), ("train.scale_augment", "1.6")]);
        let own = recipe(&[("model.dropout", "0.0"), ("train.scale_augment", "1.6")]);
        let k6 = recipe(&[("model.dropout", "0.0")]);
        let runs = [
            ("eth", "k20", &own),
            ("hotel", "k20", &usual),
            ("univ", "k20", &usual),
            ("eth", "k6-seed0", &k6),
            ("hotel", "k6-seed0", &k6),
            ("zara1", "mlp-k1", &usual),
        ];
        assert_eq!(
            differing(&runs),
            ["`eth/k20`: `model.dropout = 0.0` (other splits: `0.1`)"]
        );
    }

    #[test]
    fn a_setting_only_one_side_has_reads_unset() {
        let a = recipe(&[("train.x", "1")]);
        let b = recipe(&[]);
        let runs = [("eth", "v", &b), ("hotel", "v", &a), ("univ", "v", &a)];
        assert_eq!(
            differing(&runs),
            ["`eth/v`: `train.x = unset` (other splits: `1`)"]
        );
        // A tie goes to the recipe met first: the later split is the one named.
        let runs = [("eth", "v", &a), ("hotel", "v", &b)];
        assert_eq!(
            differing(&runs),
            ["`hotel/v`: `train.x = unset` (other splits: `1`)"]
        );
    }
}
