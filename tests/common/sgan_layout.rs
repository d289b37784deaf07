//! The Social-GAN leave-one-out layout of ETH/UCY, for tests that need a data root of that
//! shape without the data: the scene files, which scenes each split tests on, and a writer.
#![allow(dead_code)] // each test file uses a different subset

use std::path::Path;

/// The eight recordings, as the split's file names spell them.
pub const SCENES: [&str; 8] = [
    "biwi_eth",
    "biwi_hotel",
    "crowds_zara01",
    "crowds_zara02",
    "crowds_zara03",
    "students001",
    "students003",
    "uni_examples",
];

/// The five splits.
pub const SPLITS: [&str; 5] = ["eth", "hotel", "univ", "zara1", "zara2"];

/// The scenes each split tests on (every other scene is in its train and val parts).
pub fn test_scenes(split: &str) -> &'static [&'static str] {
    match split {
        "eth" => &["biwi_eth"],
        "hotel" => &["biwi_hotel"],
        "univ" => &["students001", "students003"],
        "zara1" => &["crowds_zara01"],
        _ => &["crowds_zara02"],
    }
}

/// Writes `<root>/eth_ucy/<split>/{train,val,test}` as the Social-GAN split has them: a
/// split's test scenes whole in `test/` (`<scene>.txt`), every other scene's
/// `<scene>_train.txt` and `<scene>_val.txt` in `train/` and `val/`. Every file of scene
/// `SCENES[i]` holds `text(i)`.
pub fn write_layout(root: &Path, text: &dyn Fn(usize) -> String) {
    for split in SPLITS {
        let base = root.join("eth_ucy").join(split);
        for part in ["train", "val", "test"] {
            std::fs::create_dir_all(base.join(part)).unwrap();
        }
        for (i, scene) in SCENES.iter().enumerate() {
            if test_scenes(split).contains(scene) {
                std::fs::write(base.join("test").join(format!("{scene}.txt")), text(i)).unwrap();
            } else {
                for part in ["train", "val"] {
                    let file = base.join(part).join(format!("{scene}_{part}.txt"));
                    std::fs::write(file, text(i)).unwrap();
                }
            }
        }
    }
}
