//! Errors of reading and preparing datasets: each names the file, and the line where there is one.

use std::fmt;
use std::path::PathBuf;

/// What went wrong with a dataset.
#[derive(Debug)]
pub enum DataError {
    /// A file or directory could not be read.
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A line of a file is malformed.
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A dataset, split or part holds nothing usable.
    Empty {
        /// What is empty, and why.
        message: String,
    },
    /// The request itself is invalid (unknown split, impossible window length, ...).
    Invalid {
        /// What is wrong.
        message: String,
    },
}

impl fmt::Display for DataError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io { path, source } => write!(f, "{}: {source}", path.display()),
            Self::Parse {
                path,
                line,
                message,
            } => write!(f, "{}:{line}: {message}", path.display()),
            Self::Empty { message } | Self::Invalid { message } => write!(f, "{message}"),
        }
    }
}

impl std::error::Error for DataError {}

/// The error's message, for callers that report errors as text (the `rankformer` binary's
/// commands return `Result<_, String>`), so that `?` carries a `DataError` there.
impl From<DataError> for String {
    fn from(e: DataError) -> Self {
        e.to_string()
    }
}
