//! One process a directory: an advisory lock on a file inside it, held while the process
//! lives (the kernel drops it when the process ends, however it ends).

use std::fs::{File, TryLockError};
use std::path::{Path, PathBuf};

/// The name of the lock file inside a locked directory.
pub const LOCK_FILE: &str = ".lock";

/// Why a directory could not be locked.
#[derive(Debug)]
pub enum LockError {
    /// Another process holds the directory.
    Busy {
        /// The directory.
        dir: PathBuf,
    },
    /// The lock file could not be opened or locked.
    Io {
        /// The lock file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

impl std::fmt::Display for LockError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Busy { dir } => write!(
                f,
                "{} is in use by another process (its lock file {LOCK_FILE} is held); \
                 wait for it to finish or choose another directory",
                dir.display()
            ),
            Self::Io { path, source } => write!(f, "{}: {source}", path.display()),
        }
    }
}

impl std::error::Error for LockError {}

/// An exclusive hold on a directory, released when dropped (or when the process dies).
#[derive(Debug)]
pub struct DirLock {
    _file: File,
    dir: PathBuf,
}

impl DirLock {
    /// Takes the directory `dir` (which must exist) for this process, without waiting.
    ///
    /// # Errors
    /// [`LockError::Busy`] if another process (or another `DirLock` of this one) holds it;
    /// [`LockError::Io`] if the lock file cannot be opened.
    pub fn acquire(dir: &Path) -> Result<Self, LockError> {
        let path = dir.join(LOCK_FILE);
        let io = |source| LockError::Io {
            path: path.clone(),
            source,
        };
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => Ok(Self {
                _file: file,
                dir: dir.to_path_buf(),
            }),
            Err(TryLockError::WouldBlock) => Err(LockError::Busy {
                dir: dir.to_path_buf(),
            }),
            Err(TryLockError::Error(e)) => Err(io(e)),
        }
    }

    /// The locked directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

/// Removes the temporary files that [`atomic_write`](crate::atomic_write) leaves behind when
/// a process is killed mid-write (`.<name>.tmp.<pid>[.<n>]`) from the directory `lock`
/// holds: with the lock held, no other process of this project is writing there. Returns the
/// names removed.
///
/// # Errors
/// An I/O error listing the directory or removing a file.
pub fn remove_stale_temporaries(lock: &DirLock) -> std::io::Result<Vec<String>> {
    let mut removed = Vec::new();
    for entry in std::fs::read_dir(lock.dir())? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let temporary = name.starts_with('.') && name.contains(".tmp.");
        if temporary && entry.file_type()?.is_file() {
            std::fs::remove_file(entry.path())?;
            removed.push(name);
        }
    }
    removed.sort();
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_hold_is_refused_until_the_first_is_dropped() {
        let dir = std::env::temp_dir().join(format!("fsio-lock-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let first = DirLock::acquire(&dir).unwrap();
        let err = DirLock::acquire(&dir).unwrap_err();
        assert!(matches!(err, LockError::Busy { .. }), "{err}");
        assert!(err.to_string().contains("in use by another process"));
        drop(first);
        let again = DirLock::acquire(&dir).unwrap();
        std::fs::write(dir.join(".best.safetensors.tmp.123"), b"half").unwrap();
        std::fs::write(dir.join("metrics.csv"), b"kept").unwrap();
        let removed = remove_stale_temporaries(&again).unwrap();
        assert_eq!(removed, vec![".best.safetensors.tmp.123".to_string()]);
        assert!(dir.join("metrics.csv").exists());
    }
}
