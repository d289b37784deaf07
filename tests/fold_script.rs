//! `scripts/cross_scene_folds.sh`: on a data root laid out as the Social-GAN split (empty
//! files with the real names), every fold of both layouts trains on the other recording
//! sites only and never reads a file of its split's test part; with `--unseen-test` each
//! fold picks its epoch on the training sites' validation files and is scored on every
//! file of the held-out site (`docs/results-tried.md`, session 29).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "common/sgan_layout.rs"]
mod sgan_layout;

use sgan_layout::{SCENES, test_scenes, write_layout};

/// The recording site of a Social-GAN file name, as the script groups them.
fn site(name: &str) -> &'static str {
    if name.starts_with("biwi_eth") {
        "eth"
    } else if name.starts_with("biwi_hotel") {
        "hotel"
    } else if name.starts_with("crowds_zara") {
        "zara"
    } else {
        "univ"
    }
}

/// A scratch directory under the target dir, emptied first.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The `(part, file name)` each link of a fold folder points at, relative to the data root.
fn targets(root: &Path, folder: &Path) -> BTreeSet<(String, String, String)> {
    std::fs::read_dir(folder)
        .unwrap()
        .map(|e| {
            let link = std::fs::read_link(e.unwrap().path()).unwrap();
            let rel = link.strip_prefix(root.join("eth_ucy")).unwrap();
            let parts: Vec<String> = rel
                .iter()
                .map(|c| c.to_string_lossy().into_owned())
                .collect();
            assert_eq!(parts.len(), 3, "{}", link.display());
            (parts[0].clone(), parts[1].clone(), parts[2].clone())
        })
        .collect()
}

fn run_script(root: &Path, out: &Path, unseen_test: bool) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/cross_scene_folds.sh");
    let mut cmd = Command::new("bash");
    cmd.arg(script);
    if unseen_test {
        cmd.arg("--unseen-test");
    }
    let output = cmd.arg(root).arg(out).output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// Checks every fold of one layout; returns how many there were.
fn check_folds(root: &Path, out: &Path, unseen_test: bool) -> usize {
    let mut folds = 0;
    for entry in std::fs::read_dir(out.join("eth_ucy")).unwrap() {
        let fold = entry.unwrap().path();
        let name = fold.file_name().unwrap().to_string_lossy().into_owned();
        let (split, held) = name.split_once('.').unwrap();
        let [train, val, test] =
            ["train", "val", "test"].map(|part| targets(root, &fold.join(part)));
        for (s, part, file) in train.iter().chain(&val).chain(&test) {
            assert_eq!(s, split, "{name}: {file} comes from another split");
            assert_ne!(
                part, "test",
                "{name} reads {file}, of the split's test part"
            );
        }
        for (_, part, file) in &train {
            assert_eq!(part, "train", "{name}");
            assert_ne!(site(file), held, "{name} trains on {file}");
        }
        let expected_val: BTreeSet<_> = SCENES
            .iter()
            .filter(|s| !test_scenes(split).contains(s))
            .filter(|s| (site(s) == held) != unseen_test)
            .map(|s| (split.to_string(), "val".to_string(), format!("{s}_val.txt")))
            .collect();
        assert_eq!(val, expected_val, "{name}: validation files");
        let mut expected_test = BTreeSet::new();
        for s in SCENES
            .iter()
            .filter(|s| !test_scenes(split).contains(s) && site(s) == held)
        {
            expected_test.insert((split.to_string(), "val".into(), format!("{s}_val.txt")));
            if unseen_test {
                expected_test.insert((split.to_string(), "train".into(), format!("{s}_train.txt")));
            }
        }
        assert_eq!(test, expected_test, "{name}: held-out files");
        assert!(!train.is_empty() && !test.is_empty(), "{name}");
        folds += 1;
    }
    folds
}

#[test]
fn both_fold_layouts_hold_out_one_site_and_never_read_a_test_file() {
    let dir = scratch("fold_script");
    let root = dir.join("data");
    write_layout(&root, &|_| String::new());
    let root = root.canonicalize().unwrap();
    for unseen_test in [false, true] {
        let out = dir.join(if unseen_test { "nested" } else { "plain" });
        run_script(&root, &out, unseen_test);
        // eth and hotel: 3 sites to hold out; univ, zara1, zara2: 4.
        assert_eq!(check_folds(&root, &out, unseen_test), 18, "{unseen_test}");
    }
}

#[test]
fn a_wrong_argument_list_gets_the_usage_and_exit_code_2() {
    let dir = scratch("fold_script_usage");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/cross_scene_folds.sh");
    let out = Command::new("bash")
        .arg(script)
        .args(["--nested", "a", "b"])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("usage"));
}
