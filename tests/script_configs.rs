//! The run configs under `scripts/`: each one parses and validates, and the eth split's
//! best-of-20 config is the pedestrian K=20 recipe without exactly the three changes its
//! header names (`docs/results-tried.md`, session 26), and the best-of-6 config of every split
//! its split's K=20 recipe with the endpoint term at 1.0 (sessions 27, 29 and 41).

use std::path::Path;

use rankformer::train::RunConfig;

fn load(name: &str) -> RunConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scripts")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
    RunConfig::from_toml(&text).unwrap_or_else(|e| panic!("{name}: {e}"))
}

#[test]
fn every_script_config_parses_and_validates() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts");
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".toml"))
        .collect();
    names.sort();
    assert!(names.len() >= 6, "{names:?}");
    for name in &names {
        let c = load(name);
        c.model
            .validate()
            .unwrap_or_else(|e| panic!("{name} [model]: {e}"));
        c.train
            .validate()
            .unwrap_or_else(|e| panic!("{name} [train]: {e}"));
    }
}

#[test]
fn the_eth_k20_config_drops_exactly_the_three_fold_chosen_changes() {
    let all = load("eth_ucy_k20.toml");
    let eth = load("eth_ucy_k20_eth.toml");
    assert_eq!(
        (
            all.model.neighbour_dropout,
            all.model.dropout,
            all.train.scale_augment
        ),
        (0.5, 0.1, 1.6)
    );
    assert_eq!(
        (
            eth.model.neighbour_dropout,
            eth.model.dropout,
            eth.train.scale_augment
        ),
        (0.0, 0.0, 1.0)
    );
    let mut back = eth.clone();
    back.model.neighbour_dropout = all.model.neighbour_dropout;
    back.model.dropout = all.model.dropout;
    back.train.scale_augment = all.train.scale_augment;
    assert_eq!(back, all, "anything else differs");
}

#[test]
fn the_best_of_6_configs_are_the_k20_recipes_with_the_endpoint_term_at_one() {
    // The eth split's: its own K=20 recipe with the term at 1.0 (sessions 27 and 41).
    let eth_k20 = load("eth_ucy_k20_eth.toml");
    let eth = load("eth_ucy_k6min_eth.toml");
    assert_eq!(
        (eth_k20.train.endpoint_weight, eth.train.endpoint_weight),
        (0.5, 1.0)
    );
    let mut back = eth.clone();
    back.train.endpoint_weight = eth_k20.train.endpoint_weight;
    assert_eq!(back, eth_k20, "anything else differs");
    // The four other splits': the recipe of scripts/eth_ucy_k20.toml with the term at 1.0 and
    // the ranker reading the paths (session 33), which the eth split's own data did not keep.
    let all = load("eth_ucy_k20.toml");
    let k6 = load("eth_ucy_k6min.toml");
    assert!(k6.model.ranker_sees_paths && !eth.model.ranker_sees_paths);
    assert_eq!(
        (all.train.endpoint_weight, k6.train.endpoint_weight),
        (0.5, 1.0)
    );
    let mut back = k6.clone();
    back.model.ranker_sees_paths = false;
    back.train.endpoint_weight = all.train.endpoint_weight;
    assert_eq!(back, all, "anything else differs");
}
