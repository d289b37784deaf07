//! Any CSV or TSV of trajectories: a column map (frame or time, agent id, x, y), delimiter,
//! header or not, a unit scale and a time step.

use std::path::{Path, PathBuf};

use crate::error::DataError;
use crate::eth_ucy::{RowCollector, parse_coord, parse_id};
use crate::track::{Recording, Row};

/// A column, by 0-based index or by header name.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Column {
    /// 0-based position.
    Index(usize),
    /// Header name (needs `has_header`).
    Name(String),
}

/// How to read a file.
#[derive(Clone, Debug)]
pub struct CsvConfig {
    /// Field delimiter (`b','`, `b'\t'`, `b';'`, ...).
    pub delimiter: u8,
    /// Whether the first record is a header.
    pub has_header: bool,
    /// Frame id column, or a time column when `time_step` is set.
    pub frame: Column,
    /// Agent id column.
    pub agent: Column,
    /// x column.
    pub x: Column,
    /// y column.
    pub y: Column,
    /// Multiplies x and y (metres per unit: e.g. metres per pixel).
    pub scale: f64,
    /// When set, the frame column holds times in seconds and frame = round(time / step).
    pub time_step: Option<f64>,
}

impl CsvConfig {
    /// ETH/UCY-like layout: tab-separated, no header, `frame agent x y` first (extra columns
    /// ignored), unit scale. `vtp_tl` files read with this.
    pub fn frame_agent_x_y_tsv() -> Self {
        Self {
            delimiter: b'\t',
            has_header: false,
            frame: Column::Index(0),
            agent: Column::Index(1),
            x: Column::Index(2),
            y: Column::Index(3),
            scale: 1.0,
            time_step: None,
        }
    }
}

/// An open delimited file with what every reader here needs: header lookup that names the
/// file and the missing column, and records numbered by line, blank ones skipped.
pub(crate) struct Delimited {
    path: PathBuf,
    reader: csv::Reader<std::fs::File>,
    headers: Option<csv::StringRecord>,
}

impl Delimited {
    /// Opens `path`; with `has_header` the first record is read as the header.
    pub(crate) fn open(path: &Path, delimiter: u8, has_header: bool) -> Result<Self, DataError> {
        let mut reader = csv::ReaderBuilder::new()
            .delimiter(delimiter)
            .has_headers(has_header)
            .flexible(true)
            .trim(csv::Trim::All)
            .from_path(path)
            .map_err(|e| DataError::Io {
                path: path.to_path_buf(),
                source: std::io::Error::other(e.to_string()),
            })?;
        let headers = if has_header {
            let h = reader.headers().map_err(|e| DataError::Parse {
                path: path.to_path_buf(),
                line: 1,
                message: e.to_string(),
            })?;
            Some(h.clone())
        } else {
            None
        };
        Ok(Self {
            path: path.to_path_buf(),
            reader,
            headers,
        })
    }

    /// A parse error at `line` of this file.
    pub(crate) fn error(&self, line: usize, message: String) -> DataError {
        DataError::Parse {
            path: self.path.clone(),
            line,
            message,
        }
    }

    /// The index of header column `name` (used for `what`).
    pub(crate) fn column(&self, name: &str, what: &str) -> Result<usize, DataError> {
        let Some(h) = &self.headers else {
            return Err(DataError::Invalid {
                message: format!(
                    "column `{name}` named for {what}, but the file is read without a header"
                ),
            });
        };
        h.iter().position(|f| f == name).ok_or_else(|| {
            self.error(
                1,
                format!(
                    "missing header column `{name}` for {what} (header has: {})",
                    h.iter().collect::<Vec<_>>().join(", ")
                ),
            )
        })
    }

    /// Every non-blank record with its line number, each checked to hold `needed` fields.
    pub(crate) fn records(
        &mut self,
        needed: usize,
    ) -> Result<Vec<(usize, csv::StringRecord)>, DataError> {
        let mut out = Vec::new();
        for record in self.reader.records() {
            let record = record.map_err(|e| DataError::Parse {
                path: self.path.clone(),
                line: e.position().map_or(0, |p| p.line() as usize),
                message: e.to_string(),
            })?;
            let line = record.position().map_or(0, |p| p.line() as usize);
            if record.iter().all(str::is_empty) {
                continue;
            }
            if record.len() < needed {
                return Err(self.error(
                    line,
                    format!("too few columns: need {needed}, found {}", record.len()),
                ));
            }
            out.push((line, record));
        }
        Ok(out)
    }
}

/// Reads one file with `config`.
///
/// # Errors
/// [`DataError::Io`] if unreadable; [`DataError::Parse`] naming the file and line for a
/// missing header column, too few fields, a non-number, NaN or infinity, time going backwards
/// or a repeated (frame, agent) pair; [`DataError::Invalid`] for an unusable configuration.
pub fn read_csv(path: &Path, config: &CsvConfig) -> Result<Recording, DataError> {
    if !(config.scale.is_finite() && config.scale > 0.0)
        || config
            .time_step
            .is_some_and(|s| !(s.is_finite() && s > 0.0))
    {
        return Err(DataError::Invalid {
            message: "scale and time step must be positive and finite".into(),
        });
    }
    let mut file = Delimited::open(path, config.delimiter, config.has_header)?;
    let resolve = |c: &Column, what: &str| match c {
        Column::Index(i) => Ok(*i),
        Column::Name(n) => file.column(n, what),
    };
    let cols = [
        resolve(&config.frame, "frame")?,
        resolve(&config.agent, "agent")?,
        resolve(&config.x, "x")?,
        resolve(&config.y, "y")?,
    ];
    let needed = cols.iter().max().unwrap() + 1;
    let mut rows = RowCollector::new(path);
    for (line, record) in file.records(needed)? {
        let err = |m: String| file.error(line, m);
        let frame = match config.time_step {
            None => parse_id(&record[cols[0]], "frame").map_err(err)?,
            Some(step) => {
                let t = parse_coord(&record[cols[0]], "time").map_err(err)?;
                let frame = (t / step).round();
                if frame.abs() > crate::eth_ucy::MAX_EXACT_INTEGER {
                    return Err(err(format!(
                        "time `{}` is {frame:e} steps of {step}, beyond the 2^53 frames \
                         the reader counts exactly",
                        &record[cols[0]]
                    )));
                }
                frame as i64
            }
        };
        let agent = parse_id(&record[cols[1]], "agent id").map_err(err)?;
        let x = parse_coord(&record[cols[2]], "x").map_err(err)? * config.scale;
        let y = parse_coord(&record[cols[3]], "y").map_err(err)? * config.scale;
        rows.push(line, Row { frame, agent, x, y })?;
    }
    Ok(rows.finish())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(name: &str, text: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("trajdata-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn header_names_time_column_and_scale() {
        let p = write(
            "h.csv",
            "t,id,px,py,extra\n0.0,1,10,20,a\n0.5,1,11,20,b\n0.5,2,0,0,c\n",
        );
        let cfg = CsvConfig {
            delimiter: b',',
            has_header: true,
            frame: Column::Name("t".into()),
            agent: Column::Name("id".into()),
            x: Column::Name("px".into()),
            y: Column::Name("py".into()),
            scale: 0.1,
            time_step: Some(0.5),
        };
        let r = read_csv(&p, &cfg).unwrap();
        assert_eq!(r.frames(), vec![0, 1]);
        assert_eq!(
            r.rows[1],
            Row {
                frame: 1,
                agent: 1,
                x: 1.1,
                y: 2.0
            }
        );
    }

    #[test]
    fn errors_name_file_line_and_column() {
        let base = CsvConfig {
            delimiter: b',',
            has_header: true,
            frame: Column::Name("frame".into()),
            ..CsvConfig::frame_agent_x_y_tsv()
        };
        let p = write("m.csv", "f,id,x,y\n0,1,2,3\n");
        let e = read_csv(&p, &base).unwrap_err().to_string();
        assert!(e.contains("m.csv:1: missing header column `frame`"), "{e}");
        let p = write("n.csv", "frame,id,x,y\n0,1,2,3\n1,1,2\n");
        let e = read_csv(&p, &base).unwrap_err().to_string();
        assert!(e.contains("n.csv:3: too few columns"), "{e}");
        let p = write("o.csv", "frame,id,x,y\n0,1,2,3\n1,1,nan,3\n");
        let e = read_csv(&p, &base).unwrap_err().to_string();
        assert!(e.contains("o.csv:3: x `nan` is NaN or infinite"), "{e}");
    }
}
