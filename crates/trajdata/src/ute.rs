//! UTE vehicle tracks (the paper's SQM sites): the processed CSV with columns found by header
//! name through a configurable column map, resampled to a chosen step; and the raw pixel
//! layout `frame,car_id,left,top,width,height` with a metres-per-pixel scale.
//!
//! What is known of the format is in `../shared/data/ute/SOURCE.md`: `VehicleID`, `Time(s)`,
//! `LaneID`, `x-axis position(m)`, `Speed(m/s)`, ...; the lateral column's name is unknown, so
//! every name is a setting.

use std::collections::BTreeMap;
use std::path::Path;

use crate::csv_reader::Delimited;
use crate::error::DataError;
use crate::eth_ucy::{RowCollector, parse_coord, parse_id};
use crate::track::{Recording, Row};

/// Header names of the processed UTE CSV.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UteColumns {
    /// Track id column.
    pub vehicle: String,
    /// Time in seconds.
    pub time: String,
    /// Longitudinal position in metres.
    pub x: String,
    /// Lateral position in metres (name not confirmed by any real file).
    pub y: String,
}

impl Default for UteColumns {
    fn default() -> Self {
        Self {
            vehicle: "VehicleID".into(),
            time: "Time(s)".into(),
            x: "x-axis position(m)".into(),
            y: "y-axis position(m)".into(),
        }
    }
}

/// Reads a processed UTE CSV and resamples every vehicle to `step` seconds by linear
/// interpolation inside its own observed time span (never extrapolated), so frame `f` is
/// time `f·step`.
///
/// # Errors
/// [`DataError::Parse`] naming the file and line for a missing header column, a non-number,
/// NaN or infinity, a vehicle's time going backwards or repeating; [`DataError::Invalid`] for
/// a non-positive step.
pub fn read_ute(path: &Path, columns: &UteColumns, step: f64) -> Result<Recording, DataError> {
    if !(step.is_finite() && step > 0.0) {
        return Err(DataError::Invalid {
            message: format!("resampling step {step} s must be positive"),
        });
    }
    let mut file = Delimited::open(path, b',', true)?;
    let cols = [
        file.column(&columns.vehicle, "the vehicle id")?,
        file.column(&columns.time, "the time")?,
        file.column(&columns.x, "x")?,
        file.column(&columns.y, "y")?,
    ];
    let needed = cols.iter().max().unwrap() + 1;
    let mut tracks: BTreeMap<i64, Vec<(f64, f64, f64, usize)>> = BTreeMap::new();
    for (line, record) in file.records(needed)? {
        let err = |m: String| file.error(line, m);
        let id = parse_id(&record[cols[0]], &columns.vehicle).map_err(err)?;
        let t = parse_coord(&record[cols[1]], &columns.time).map_err(err)?;
        let x = parse_coord(&record[cols[2]], &columns.x).map_err(err)?;
        let y = parse_coord(&record[cols[3]], &columns.y).map_err(err)?;
        let track = tracks.entry(id).or_default();
        if let Some(&(last, _, _, prev_line)) = track.last()
            && t <= last
        {
            return Err(err(format!(
                "vehicle {id}: time {t} s does not come after {last} s (line {prev_line})"
            )));
        }
        track.push((t, x, y, line));
    }
    let mut rows = Vec::new();
    for (&id, track) in &tracks {
        // Times are decimal text: 0.7 s / 0.1 s is 6.999…; snap within a millionth of a frame.
        const SNAP: f64 = 1e-6;
        let first = (track[0].0 / step - SNAP).ceil() as i64;
        let last = (track[track.len() - 1].0 / step + SNAP).floor() as i64;
        let mut k = 0;
        for frame in first..=last {
            let t = frame as f64 * step;
            while k + 1 < track.len() && track[k + 1].0 <= t + SNAP * step {
                k += 1;
            }
            let (t0, x0, y0, _) = track[k];
            let (x, y) = if k + 1 < track.len() && t > t0 + SNAP * step {
                let (t1, x1, y1, _) = track[k + 1];
                let w = (t - t0) / (t1 - t0);
                (x0 + w * (x1 - x0), y0 + w * (y1 - y0))
            } else {
                (x0, y0)
            };
            rows.push(Row {
                frame,
                agent: id,
                x,
                y,
            });
        }
    }
    rows.sort_by_key(|r| (r.frame, r.agent));
    Ok(Recording {
        path: path.to_path_buf(),
        rows,
    })
}

/// Reads raw pixel tracks `frame,car_id,left,top,width,height` (header required): positions
/// are box centres times `metres_per_pixel`.
///
/// # Errors
/// As [`read_ute`], plus a repeated (frame, car) pair or frames going backwards.
pub fn read_ute_pixels(path: &Path, metres_per_pixel: f64) -> Result<Recording, DataError> {
    if !(metres_per_pixel.is_finite() && metres_per_pixel > 0.0) {
        return Err(DataError::Invalid {
            message: format!("scale {metres_per_pixel} m/px must be positive"),
        });
    }
    let mut file = Delimited::open(path, b',', true)?;
    let mut cols = [0usize; 6];
    for (slot, name) in cols
        .iter_mut()
        .zip(["frame", "car_id", "left", "top", "width", "height"])
    {
        *slot = file.column(name, "the pixel layout")?;
    }
    let needed = cols.iter().max().unwrap() + 1;
    let mut rows = RowCollector::new(path);
    for (line, record) in file.records(needed)? {
        let err = |m: String| file.error(line, m);
        let num = |i: usize, what: &str| parse_coord(&record[cols[i]], what).map_err(err);
        let frame = parse_id(&record[cols[0]], "frame").map_err(err)?;
        let agent = parse_id(&record[cols[1]], "car_id").map_err(err)?;
        let (left, top, w, h) = (
            num(2, "left")?,
            num(3, "top")?,
            num(4, "width")?,
            num(5, "height")?,
        );
        rows.push(
            line,
            Row {
                frame,
                agent,
                x: (left + w / 2.0) * metres_per_pixel,
                y: (top + h / 2.0) * metres_per_pixel,
            },
        )?;
    }
    Ok(rows.finish())
}

/// The paper's UTE setup: train on SQM-W and SQM-N_up, test on SQM-N_down. Which files are
/// which is decided by name (case-insensitive): `sqm-w…` or `sqm-n…up…` train, `sqm-n…down…`
/// test, so the real files drop in under their site names.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UteFileSets {
    /// Training files.
    pub train: Vec<std::path::PathBuf>,
    /// Test files.
    pub test: Vec<std::path::PathBuf>,
}

/// Finds the paper's file sets among the `*.csv` files of `root`.
///
/// # Errors
/// [`DataError::Io`] if `root` is unreadable; [`DataError::Empty`] naming what was found when
/// either set is empty.
pub fn paper_file_sets(root: &Path) -> Result<UteFileSets, DataError> {
    let entries = std::fs::read_dir(root).map_err(|source| DataError::Io {
        path: root.to_path_buf(),
        source,
    })?;
    let mut files: Vec<std::path::PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("csv")))
        .collect();
    files.sort();
    let name = |p: &std::path::PathBuf| {
        p.file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().to_lowercase())
    };
    let train: Vec<_> = files
        .iter()
        .filter(|p| {
            let n = name(p);
            n.starts_with("sqm-w") || (n.starts_with("sqm-n") && n.contains("up"))
        })
        .cloned()
        .collect();
    let test: Vec<_> = files
        .iter()
        .filter(|p| {
            let n = name(p);
            n.starts_with("sqm-n") && n.contains("down")
        })
        .cloned()
        .collect();
    if train.is_empty() || test.is_empty() {
        let found: Vec<String> = files.iter().map(name).collect();
        return Err(DataError::Empty {
            message: format!(
                "{}: the paper's UTE setup needs SQM-W* and SQM-N*up* files to train and SQM-N*down* to test; found: {}",
                root.display(),
                if found.is_empty() {
                    "no .csv files".to_string()
                } else {
                    found.join(", ")
                }
            ),
        });
    }
    Ok(UteFileSets { train, test })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_sets_follow_the_site_names() {
        let dir = std::env::temp_dir().join(format!("trajdata-ute-sets-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for f in [
            "SQM-W-1.csv",
            "SQM-W-2.csv",
            "SQM-N-4_up.csv",
            "SQM-N-4_down.csv",
            "notes.txt",
        ] {
            std::fs::write(dir.join(f), "").unwrap();
        }
        let sets = paper_file_sets(&dir).unwrap();
        let names = |v: &[std::path::PathBuf]| {
            v.iter()
                .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
                .collect::<Vec<_>>()
        };
        assert_eq!(
            names(&sets.train),
            ["SQM-N-4_up.csv", "SQM-W-1.csv", "SQM-W-2.csv"]
        );
        assert_eq!(names(&sets.test), ["SQM-N-4_down.csv"]);
        std::fs::remove_file(dir.join("SQM-N-4_down.csv")).unwrap();
        let e = paper_file_sets(&dir).unwrap_err().to_string();
        assert!(
            e.contains("SQM-N*down*") && e.contains("sqm-w-1.csv"),
            "{e}"
        );
    }
}
