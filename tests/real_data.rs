//! Tests on the real datasets. They look under `$RANKFORMER_DATA` (`.ci/run` sets it to
//! `../shared/data`): with the variable set the data must be there, without it every test says
//! that it skips. A small harness of its own (`harness = false`) so the skip is printed even
//! though libtest would capture it.

#[path = "common/shipped.rs"]
mod shipped;

use std::collections::{BTreeSet, HashMap, HashSet};
use std::path::PathBuf;

use trajdata::baseline::{Baseline, evaluate};
use trajdata::eth_ucy::{Part, SPLITS, part_files, read_part};
use trajdata::speeds::LastSpeeds;
use trajdata::stats::part_stats;
use trajdata::window::{WindowConfig, windows};

/// The ETH/UCY root, or `None` (with a message) when the variable is unset.
fn eth_ucy_root() -> Option<PathBuf> {
    match std::env::var_os(trajdata::DATA_ENV) {
        None => {
            eprintln!(
                "skipping: {} is not set, so the real ETH/UCY files are not available",
                trajdata::DATA_ENV
            );
            None
        }
        Some(root) => {
            let root = PathBuf::from(root).join("eth_ucy");
            assert!(
                root.is_dir(),
                "{} is set but {} does not exist",
                trajdata::DATA_ENV,
                root.display()
            );
            Some(root)
        }
    }
}

/// Windows and targets of one file counted the plainest way: parse every line as four
/// floats, list the distinct frames, and for every run of 20 consecutive entries count the
/// agents seen in all 20 of them; a run counts with at least two such agents.
fn naive_count(path: &PathBuf) -> (usize, usize) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut agents_at: HashMap<i64, HashSet<i64>> = HashMap::new();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|f| f.parse().unwrap())
            .collect();
        agents_at
            .entry(v[0] as i64)
            .or_default()
            .insert(v[1] as i64);
    }
    let frames: Vec<i64> = agents_at
        .keys()
        .copied()
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let (mut windows, mut targets) = (0, 0);
    for start in 0..frames.len().saturating_sub(19) {
        let mut common = agents_at[&frames[start]].clone();
        for f in &frames[start + 1..start + 20] {
            common.retain(|a| agents_at[f].contains(a));
        }
        if common.len() >= 2 {
            windows += 1;
            targets += common.len();
        }
    }
    (windows, targets)
}

fn window_and_target_counts_match_an_independent_count_on_every_split() {
    let Some(root) = eth_ucy_root() else { return };
    let config = WindowConfig::default();
    for split in SPLITS {
        for part in [Part::Train, Part::Val, Part::Test] {
            let recordings = read_part(&root, split, part).unwrap();
            let stats = part_stats(&recordings, &config);
            let (mut w, mut t) = (0, 0);
            for f in part_files(&root, split, part).unwrap() {
                let (fw, ft) = naive_count(&f);
                w += fw;
                t += ft;
            }
            assert_eq!(
                (stats.windows, stats.targets),
                (w, t),
                "{split}/{}",
                part.dir()
            );
            assert!(w > 0, "{split}/{} has no window", part.dir());
        }
    }
}

fn every_training_window_has_a_reversed_partner_on_every_split() {
    use trajdata::reversal::reversed_partners;
    let Some(root) = eth_ucy_root() else { return };
    let config = WindowConfig::default();
    for split in SPLITS {
        let recordings = read_part(&root, split, Part::Train).unwrap();
        let forward = windows(&recordings, &config).unwrap();
        let back = reversed_partners(&forward, &recordings, &config).unwrap();
        let mut extra_context = 0;
        for (f, b) in forward.iter().zip(&back) {
            // The targets' tracks run backwards, position for position.
            for (ft, bt) in f.targets().zip(b.targets()) {
                let mut reversed = ft.positions.clone();
                reversed.reverse();
                assert_eq!(
                    reversed,
                    bt.positions,
                    "{split}: {}@{}",
                    f.file,
                    f.start_frame()
                );
            }
            // Every context agent of a reversed window is seen in its observed frames.
            for a in &b.agents {
                assert!(a.positions[..8].iter().any(Option::is_some), "{split}");
            }
            extra_context += b
                .agents
                .iter()
                .filter(|a| !f.agents.iter().any(|g| g.id == a.id))
                .count();
        }
        // Some reversed windows see agents the forward window leaves out (first seen in its
        // future): the reversal is cut from the recording, not from the forward window.
        assert!(
            extra_context > 0,
            "{split}: no reversed window gained a context agent"
        );
    }
}

fn constant_velocity_on_zara1_is_the_published_figure() {
    let Some(root) = eth_ucy_root() else { return };
    let recordings = read_part(&root, "zara1", Part::Test).unwrap();
    let w = windows(&recordings, &WindowConfig::default()).unwrap();
    let cv = evaluate(Baseline::Cv, &w, 8);
    // 0.43 is the constant-velocity ADE the model issue quotes for zara1.
    assert!((cv.top1_ade - 0.43).abs() < 0.005, "cv ADE {}", cv.top1_ade);
    assert_eq!((cv.windows, cv.targets), (602, 2253));
    let linear = evaluate(Baseline::Linear, &w, 8);
    assert!(linear.top1_ade.is_finite() && linear.top1_ade > 0.0);
}

/// The eth split's test walkers are faster than nearly all of its training walkers, and the
/// other four splits' are not (`rankformer data stats`; docs/results-tried.md, session 41).
fn only_the_eth_test_part_is_faster_than_its_training_part() {
    let Some(root) = eth_ucy_root() else { return };
    let config = WindowConfig::default();
    let speeds = |split: &str, part: Part| {
        let w = windows(&read_part(&root, split, part).unwrap(), &config).unwrap();
        LastSpeeds::of(&w, config.obs, 0.4)
    };
    for split in SPLITS {
        let p99 = speeds(split, Part::Train).quantile(0.99).unwrap();
        let test = speeds(split, Part::Test);
        let share = test.share_above(p99);
        if split == "eth" {
            assert_eq!(test.len(), 181);
            assert!((share - 76.0 / 181.0).abs() < 1e-12, "eth: {share}");
            assert!((1.6..1.7).contains(&p99), "eth train p99 {p99}");
        } else {
            assert!(
                share < 0.03,
                "{split}: {share} of the test targets above p99 {p99}"
            );
        }
    }
}

fn every_zara1_scene_has_finite_states_and_batches() {
    use trajdata::batch::batch;
    use trajdata::scene::{SceneConfig, scene};
    let Some(root) = eth_ucy_root() else { return };
    let recordings = read_part(&root, "zara1", Part::Train).unwrap();
    let w = windows(&recordings, &WindowConfig::default()).unwrap();
    let scenes: Vec<_> = w
        .iter()
        .map(|w| scene(w, &SceneConfig::default(), 0.0))
        .collect();
    assert!(scenes.iter().all(|s| {
        s.world
            .iter()
            .chain(&s.local)
            .chain(&s.future)
            .all(|v| v.is_finite())
    }));
    // Targets are observed at the last observed frame, so their local position there is 0.
    for s in &scenes {
        for (a, &t) in s.target.iter().enumerate() {
            if t {
                assert_eq!(s.last_obs[a], 7);
                assert_eq!(&s.local[(a * 8 + 7) * 7..][..2], &[0.0, 0.0]);
            }
        }
    }
    let refs: Vec<_> = scenes.iter().take(8).collect();
    let b = batch(&refs, Some(32));
    assert_eq!(b.scenes, 8);
    assert!(
        b.agents
            <= 32.max(
                refs.iter()
                    .map(|s| s.target.iter().filter(|&&t| t).count())
                    .max()
                    .unwrap()
            )
    );
}

fn vtp_tl_drone_sample_loads_through_the_generic_csv_reader() {
    use trajdata::csv_reader::{CsvConfig, read_csv};
    let Some(eth_ucy) = eth_ucy_root() else {
        return;
    };
    let path = eth_ucy
        .parent()
        .unwrap()
        .join("vtp_tl/train/DJI_0590_0.txt");
    let rec = read_csv(&path, &CsvConfig::frame_agent_x_y_tsv()).unwrap();
    // SOURCE.md: 45130 rows, 85 vehicles, frames 0..6452 in steps of 1, pixel units.
    assert_eq!(rec.rows.len(), 45130);
    assert_eq!(rec.agents().len(), 85);
    assert_eq!(rec.frame_step(), Some(1));
    assert_eq!((rec.frames()[0], *rec.frames().last().unwrap()), (0, 6452));
    assert!(
        rec.rows
            .iter()
            .all(|r| (0.0..1920.0).contains(&r.x) && (0.0..1080.0).contains(&r.y))
    );
    let w = trajdata::window::windows_of(&rec, &WindowConfig::default());
    assert!(!w.is_empty());
}

fn ute_pixel_fixture_loads_with_a_scale() {
    use trajdata::ute::read_ute_pixels;
    let Some(eth_ucy) = eth_ucy_root() else {
        return;
    };
    let dir = eth_ucy.parent().unwrap().join("ute/format_fixture");
    // SOURCE.md: test1.csv 1099 rows, frames 0..15, 69 vehicles; test2.csv 551 rows, frames 0..7.
    for (file, rows, last_frame) in [("test1.csv", 1099, 15), ("test2.csv", 551, 7)] {
        let rec = read_ute_pixels(&dir.join(file), 0.1).unwrap();
        assert_eq!(rec.rows.len(), rows, "{file}");
        assert_eq!(rec.agents().len(), 69, "{file}");
        assert_eq!(*rec.frames().last().unwrap(), last_frame, "{file}");
        // Box centres in metres: left 500..5020 px plus half a width, times 0.1 m/px.
        assert!(
            rec.rows
                .iter()
                .all(|r| (50.0..510.0).contains(&r.x) && (53.0..81.0).contains(&r.y)),
            "{file}"
        );
    }
}

/// The shipped hotel model, evaluated from `models/` on its test part, scores what
/// `models/figures.csv` (and so `models/README.md`) states.
fn the_shipped_hotel_model_scores_what_its_readme_states() {
    let Some(eth_ucy) = eth_ucy_root() else {
        return;
    };
    let metrics = shipped::evaluate_shipped("hotel", Part::Test, Some(eth_ucy));
    shipped::assert_stated("hotel", "test", &metrics);
}

fn main() {
    let tests: [(&str, fn()); 8] = [
        (
            "only_the_eth_test_part_is_faster_than_its_training_part",
            only_the_eth_test_part_is_faster_than_its_training_part,
        ),
        (
            "every_training_window_has_a_reversed_partner_on_every_split",
            every_training_window_has_a_reversed_partner_on_every_split,
        ),
        (
            "the_shipped_hotel_model_scores_what_its_readme_states",
            the_shipped_hotel_model_scores_what_its_readme_states,
        ),
        (
            "ute_pixel_fixture_loads_with_a_scale",
            ute_pixel_fixture_loads_with_a_scale,
        ),
        (
            "window_and_target_counts_match_an_independent_count_on_every_split",
            window_and_target_counts_match_an_independent_count_on_every_split,
        ),
        (
            "constant_velocity_on_zara1_is_the_published_figure",
            constant_velocity_on_zara1_is_the_published_figure,
        ),
        (
            "every_zara1_scene_has_finite_states_and_batches",
            every_zara1_scene_has_finite_states_and_batches,
        ),
        (
            "vtp_tl_drone_sample_loads_through_the_generic_csv_reader",
            vtp_tl_drone_sample_loads_through_the_generic_csv_reader,
        ),
    ];
    let filter: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let selected: Vec<_> = tests
        .iter()
        .filter(|(n, _)| filter.is_empty() || filter.iter().any(|f| n.contains(f.as_str())))
        .collect();
    if std::env::var_os(trajdata::DATA_ENV).is_none() {
        for (name, _) in &selected {
            println!(
                "test {name} ... skipped: {} is not set (no real data on this machine)",
                trajdata::DATA_ENV
            );
        }
        println!("real_data: 0 passed, 0 failed, {} skipped", selected.len());
        return;
    }
    let (mut passed, mut failed) = (0, 0);
    for (name, test) in &selected {
        match std::panic::catch_unwind(test) {
            Ok(()) => {
                println!("test {name} ... ok");
                passed += 1;
            }
            Err(_) => {
                println!("test {name} ... FAILED");
                failed += 1;
            }
        }
    }
    println!("real_data: {passed} passed, {failed} failed");
    if failed > 0 {
        std::process::exit(1);
    }
}
