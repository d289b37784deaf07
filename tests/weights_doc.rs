//! `docs/weights.md` lists every tensor of the reference config with its shape: this builds
//! the model and checks the table, both ways, so the document cannot drift from the code.

use std::collections::BTreeMap;

use nn::ParamStore;
use rand::SeedableRng;
use rankformer::{ModelConfig, RankFormer};

#[test]
fn the_weights_document_lists_every_reference_tensor_and_its_shape() {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/weights.md"))
        .expect("docs/weights.md");
    let listed: BTreeMap<String, String> = doc
        .lines()
        .filter_map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            match cells.as_slice() {
                ["", name, shape, ""] if name.starts_with('`') && shape.starts_with('`') => Some((
                    name.trim_matches('`').to_string(),
                    shape.trim_matches('`').to_string(),
                )),
                _ => None,
            }
        })
        .collect();
    let mut store = ParamStore::<f32>::new();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    RankFormer::new(&mut store, &ModelConfig::default(), &mut rng);
    let built: BTreeMap<String, String> = store
        .iter()
        .map(|p| (p.name.clone(), format!("{:?}", p.value.shape())))
        .collect();
    assert_eq!(
        built.len(),
        181,
        "the reference model's tensor count changed"
    );
    assert_eq!(
        listed, built,
        "docs/weights.md and the reference model differ"
    );
}
