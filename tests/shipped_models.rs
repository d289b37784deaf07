//! The shipped models (`models/`): each file is the one `models/SHA256SUMS` names, loads as
//! the model its metadata describes, is stored in half precision with no path of the training
//! machine, and the simulator's model scores what `models/figures.csv` says (an ETH/UCY model
//! is checked with the data, in `tests/real_data.rs`).

#[path = "common/shipped.rs"]
mod shipped;

use std::collections::BTreeMap;

use sha2::{Digest, Sha256};
use shipped::{assert_stated, evaluate_shipped, models_dir};

/// `models/SHA256SUMS`: file name → hex digest.
fn listed_digests() -> BTreeMap<String, String> {
    let text = std::fs::read_to_string(models_dir().join("SHA256SUMS")).expect("models/SHA256SUMS");
    text.lines()
        .map(|l| {
            let (digest, name) = l.split_once("  ").expect("`<digest>  <file>` lines");
            (name.to_string(), digest.to_string())
        })
        .collect()
}

#[test]
fn every_shipped_file_has_the_digest_that_sha256sums_lists() {
    let listed = listed_digests();
    let names = rankformer::shipped::names_in(&models_dir());
    assert_eq!(
        names,
        [
            "eth",
            "eth-k20",
            "eth-k6-min",
            "hotel",
            "hotel-k20",
            "hotel-k6-min",
            "sim",
            "univ",
            "univ-k20",
            "univ-k6-min",
            "zara1",
            "zara1-k20",
            "zara1-k6-min",
            "zara2",
            "zara2-k20",
            "zara2-k6-min"
        ],
        "the models README.md describes"
    );
    // Sorted as file names (`eth-k20.safetensors` before `eth.safetensors`), as the map is.
    let mut files: Vec<String> = names.iter().map(|n| format!("{n}.safetensors")).collect();
    files.sort();
    assert_eq!(listed.keys().cloned().collect::<Vec<_>>(), files);
    for (file, digest) in &listed {
        let bytes = std::fs::read(models_dir().join(file)).expect("the file");
        let hex: String = Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        assert_eq!(&hex, digest, "{file}");
    }
}

#[test]
fn every_shipped_model_loads_in_half_precision_and_is_resolved_by_name() {
    for name in rankformer::shipped::names_in(&models_dir()) {
        let path = rankformer::shipped::resolve_in(&name, &models_dir()).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        assert!(
            file.tensors()
                .iter()
                .all(|(_, t)| t.dtype() == safetensors::Dtype::F16),
            "{name}: every tensor f16"
        );
        let loaded = rankformer::train::checkpoint::load_model(&path).expect("loads");
        let k = match name.as_str() {
            "sim" => 5,
            n if n.ends_with("-k20") => 20,
            _ => 6,
        };
        assert_eq!(loaded.config.model.k, k, "{name}");
        assert!(
            !loaded.config.data.contains_key("data"),
            "{name}: no data path"
        );
        assert!(
            loaded.metadata["rankformer.note"].contains("scripts/reproduce.sh"),
            "{name}: provenance"
        );
    }
}

#[test]
fn the_simulator_model_scores_what_figures_csv_states() {
    for (part, name) in [
        (trajdata::eth_ucy::Part::Test, "test"),
        (trajdata::eth_ucy::Part::Val, "val"),
    ] {
        let metrics = evaluate_shipped("sim", part, None);
        assert_stated("sim", name, &metrics);
    }
}
