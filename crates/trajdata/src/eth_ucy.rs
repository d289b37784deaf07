//! ETH/UCY in the Social-GAN leave-one-out layout: `<root>/<split>/{train,val,test}/*.txt`,
//! whitespace-separated `frame_id ped_id x y` with ids written as floats.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::error::DataError;
use crate::track::{Recording, Row};

/// The five leave-one-out splits.
pub const SPLITS: [&str; 5] = ["eth", "hotel", "univ", "zara1", "zara2"];

/// A part of a split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Part {
    /// Training files.
    Train,
    /// Validation files (model selection).
    Val,
    /// The held-out scene.
    Test,
}

impl Part {
    /// The directory name.
    pub fn dir(self) -> &'static str {
        match self {
            Part::Train => "train",
            Part::Val => "val",
            Part::Test => "test",
        }
    }
}

/// The largest coordinate magnitude a reader accepts (after any unit scale): a billion
/// metres or pixels, far beyond any scene, and small enough that squared distances stay
/// finite in f32.
pub const MAX_COORDINATE: f64 = 1e9;

/// The largest id or frame magnitude a reader accepts: up to 2^53 every integer is exactly
/// representable in the f64 it is parsed through.
pub const MAX_EXACT_INTEGER: f64 = 9_007_199_254_740_992.0;

/// Whether `v` is a coordinate the project accepts: finite and within ±[`MAX_COORDINATE`].
pub fn coordinate_in_range(v: f64) -> bool {
    v.is_finite() && v.abs() <= MAX_COORDINATE
}

/// Parses an id or frame written as a float (`"12.0"`); it must be integral and within
/// ±[`MAX_EXACT_INTEGER`]. `what` names the field in the message.
///
/// # Errors
/// A message naming `what` and the field's text.
pub fn parse_id(field: &str, what: &str) -> Result<i64, String> {
    let v: f64 = field
        .parse()
        .map_err(|_| format!("{what} `{field}` is not a number"))?;
    if !v.is_finite() {
        return Err(format!("{what} `{field}` is not finite"));
    }
    if v.fract() != 0.0 {
        return Err(format!("{what} `{field}` is not an integer"));
    }
    if v.abs() > MAX_EXACT_INTEGER {
        return Err(format!(
            "{what} `{field}` is beyond ±2^53 ({MAX_EXACT_INTEGER}), the largest integer \
             the reader keeps exactly"
        ));
    }
    Ok(v as i64)
}

/// Parses a coordinate (any finite number; the range is checked where rows are collected).
///
/// # Errors
/// A message naming `what` and the field's text.
pub fn parse_coord(field: &str, what: &str) -> Result<f64, String> {
    let v: f64 = field
        .parse()
        .map_err(|_| format!("{what} `{field}` is not a number"))?;
    if !v.is_finite() {
        return Err(format!("{what} `{field}` is NaN or infinite"));
    }
    Ok(v)
}

/// Parses the text of one file. Blank lines are skipped; every other line must hold exactly
/// four numbers. Frames must not decrease; a (frame, agent) pair may appear once.
///
/// # Errors
/// [`DataError::Parse`] naming `path`, the line and the problem.
pub fn parse(path: &Path, text: &str) -> Result<Recording, DataError> {
    let err = |line: usize, message: String| DataError::Parse {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut rows = RowCollector::new(path);
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let fields: Vec<&str> = raw.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        if fields.len() != 4 {
            let what = if fields.len() < 4 {
                "too few"
            } else {
                "too many"
            };
            return Err(err(
                line,
                format!(
                    "{what} columns: expected 4 (frame_id ped_id x y), found {}",
                    fields.len()
                ),
            ));
        }
        let frame = parse_id(fields[0], "frame_id").map_err(|m| err(line, m))?;
        let agent = parse_id(fields[1], "ped_id").map_err(|m| err(line, m))?;
        let x = parse_coord(fields[2], "x").map_err(|m| err(line, m))?;
        let y = parse_coord(fields[3], "y").map_err(|m| err(line, m))?;
        rows.push(line, Row { frame, agent, x, y })?;
    }
    Ok(rows.finish())
}

/// Collects rows in file order, rejecting time going backwards and repeated (frame, agent)
/// pairs; shared by every reader.
pub(crate) struct RowCollector {
    path: PathBuf,
    rows: Vec<Row>,
    seen: HashMap<(i64, i64), usize>,
    last_frame: i64,
}

impl RowCollector {
    pub(crate) fn new(path: &Path) -> Self {
        Self {
            path: path.to_path_buf(),
            rows: Vec::new(),
            seen: HashMap::new(),
            last_frame: i64::MIN,
        }
    }

    /// Adds the row read on `line`.
    pub(crate) fn push(&mut self, line: usize, row: Row) -> Result<(), DataError> {
        let err = |message: String| DataError::Parse {
            path: self.path.clone(),
            line,
            message,
        };
        for (axis, v) in [("x", row.x), ("y", row.y)] {
            if !coordinate_in_range(v) {
                return Err(err(format!(
                    "{axis} = {v:e} lies beyond ±{MAX_COORDINATE:e}, the largest coordinate \
                     the reader accepts (positions are kept as f32 and squared by the metrics)"
                )));
            }
        }
        if row.frame < self.last_frame {
            return Err(err(format!(
                "frame {} comes after frame {}: time goes backwards",
                row.frame, self.last_frame
            )));
        }
        if let Some(first) = self.seen.insert((row.frame, row.agent), line) {
            return Err(err(format!(
                "agent {} appears twice in frame {} (first on line {first})",
                row.agent, row.frame
            )));
        }
        self.last_frame = row.frame;
        self.rows.push(row);
        Ok(())
    }

    /// The recording, rows ordered by frame then agent.
    pub(crate) fn finish(mut self) -> Recording {
        self.rows.sort_by_key(|r| (r.frame, r.agent));
        Recording {
            path: self.path,
            rows: self.rows,
        }
    }
}

/// Reads one file.
///
/// # Errors
/// [`DataError::Io`] or [`DataError::Parse`].
pub fn read_file(path: &Path) -> Result<Recording, DataError> {
    let bytes = std::fs::read(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let text = String::from_utf8(bytes).map_err(|e| DataError::Parse {
        path: path.to_path_buf(),
        line: 1 + e.as_bytes()[..e.utf8_error().valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count(),
        message: "not UTF-8 text".into(),
    })?;
    parse(path, &text)
}

/// The `*.txt` files of `<root>/<split>/<part>`, sorted by name.
///
/// # Errors
/// [`DataError::Io`] if the directory is missing, [`DataError::Empty`] if it holds no file.
pub fn part_files(root: &Path, split: &str, part: Part) -> Result<Vec<PathBuf>, DataError> {
    let dir = root.join(split).join(part.dir());
    let entries = std::fs::read_dir(&dir).map_err(|source| {
        let hint = if root.join(split).is_dir() {
            String::new()
        } else {
            format!(
                " (no split `{split}` under {}; the splits are {})",
                root.display(),
                SPLITS.join(", ")
            )
        };
        DataError::Io {
            path: dir.clone(),
            source: std::io::Error::new(source.kind(), format!("{source}{hint}")),
        }
    })?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "txt"))
        .collect();
    if let Some(odd) = files.iter().find(|p| !p.is_file()) {
        return Err(DataError::Invalid {
            message: format!(
                "{}: named like a data file but not a regular file (a directory, a device or \
                 a broken link); move it out of {}",
                odd.display(),
                dir.display()
            ),
        });
    }
    files.sort();
    if files.is_empty() {
        return Err(DataError::Empty {
            message: format!("{}: no .txt files", dir.display()),
        });
    }
    Ok(files)
}

/// Reads every file of a part of a split.
///
/// # Errors
/// As [`part_files`] and [`read_file`]; [`DataError::Empty`] if no file holds a row.
pub fn read_part(root: &Path, split: &str, part: Part) -> Result<Vec<Recording>, DataError> {
    let recordings: Vec<Recording> = part_files(root, split, part)?
        .iter()
        .map(|p| read_file(p))
        .collect::<Result<_, _>>()?;
    if recordings.iter().all(|r| r.rows.is_empty()) {
        return Err(DataError::Empty {
            message: format!(
                "{}: every file is empty",
                root.join(split).join(part.dir()).display()
            ),
        });
    }
    Ok(recordings)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> PathBuf {
        PathBuf::from("scene.txt")
    }

    #[test]
    fn the_largest_exact_integer_is_an_id() {
        let r = parse(&p(), "0 9007199254740992 1 2\n").unwrap();
        assert_eq!(r.rows[0].agent, 1 << 53);
    }

    #[test]
    fn a_directory_named_like_a_data_file_is_an_error() {
        let root = std::env::temp_dir().join(format!("ethucy-dir-{}", std::process::id()));
        let part = root.join("zara1").join("train");
        std::fs::create_dir_all(part.join("odd.txt")).unwrap();
        std::fs::write(part.join("a.txt"), "0 1 2 3\n").unwrap();
        let e = part_files(&root, "zara1", Part::Train)
            .unwrap_err()
            .to_string();
        let _ = std::fs::remove_dir_all(&root);
        assert!(
            e.contains("odd.txt: named like a data file but not a regular file"),
            "{e}"
        );
    }

    #[test]
    fn parses_float_ids_and_skips_blank_lines() {
        let r = parse(
            &p(),
            "0.0\t1.0\t1.5\t2.5\n\n10.0\t1.0\t1.6\t2.4\n10\t2\t3\t4\n",
        )
        .unwrap();
        assert_eq!(r.rows.len(), 3);
        assert_eq!(
            r.rows[2],
            Row {
                frame: 10,
                agent: 2,
                x: 3.0,
                y: 4.0
            }
        );
        assert_eq!(r.frames(), vec![0, 10]);
    }

    #[test]
    fn every_malformed_line_names_file_line_and_problem() {
        let cases = [
            ("0 1 2\n", "scene.txt:1: too few columns"),
            ("0 1 2 3 4\n", "scene.txt:1: too many columns"),
            ("0 1 2 3\n0 1 x 3\n", "scene.txt:2: x `x` is not a number"),
            ("0 1 NaN 3\n", "scene.txt:1: x `NaN` is NaN or infinite"),
            ("0 1 2 inf\n", "scene.txt:1: y `inf` is NaN or infinite"),
            ("0 1.5 2 3\n", "scene.txt:1: ped_id `1.5` is not an integer"),
            (
                "0 1e16 2 3\n",
                "scene.txt:1: ped_id `1e16` is beyond ±2^53 (9007199254740992)",
            ),
            ("0 1 1e300 3\n", "scene.txt:1: x = 1e300 lies beyond ±1e9"),
            ("0 1 2 -2e9\n", "scene.txt:1: y = -2e9 lies beyond ±1e9"),
            (
                "10 1 2 3\n0 1 2 3\n",
                "scene.txt:2: frame 0 comes after frame 10",
            ),
            (
                "0 1 2 3\n0 2 2 3\n0 1 5 5\n",
                "scene.txt:3: agent 1 appears twice in frame 0 (first on line 1)",
            ),
        ];
        for (text, want) in cases {
            let e = parse(&p(), text).unwrap_err().to_string();
            assert!(e.starts_with(want), "{text:?}: got `{e}`, want `{want}`");
        }
    }
}
