//! Atomic, link-following, device-safe writes.

use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Symbolic links followed before a path is declared a loop (Linux's own limit).
const MAX_LINKS: usize = 40;

/// Temporary names unique within the process (several threads may write at once).
static TEMPORARIES: AtomicU64 = AtomicU64::new(0);

/// The path that a write to `path` lands on: `path` itself, or, where it is a symbolic link
/// (a chain of them), the final target, relative targets read against the link's directory.
/// A dangling link resolves to the path it names (the write creates that file).
///
/// # Errors
/// An I/O error reading a link, or more than 40 links in a chain.
pub fn resolve_links(path: &Path) -> io::Result<PathBuf> {
    let mut current = path.to_path_buf();
    for _ in 0..MAX_LINKS {
        match std::fs::symlink_metadata(&current) {
            Ok(meta) if meta.file_type().is_symlink() => {
                let target = std::fs::read_link(&current)?;
                current = if target.is_absolute() {
                    target
                } else {
                    current
                        .parent()
                        .unwrap_or_else(|| Path::new("."))
                        .join(target)
                };
            }
            _ => return Ok(current),
        }
    }
    Err(io::Error::other(format!(
        "more than {MAX_LINKS} symbolic links from {}",
        path.display()
    )))
}

/// Writes `bytes` to `path` so that no reader ever sees a partial file.
///
/// A regular file (or a new one) is written into a temporary file in the same directory,
/// flushed to disk, then renamed over the target (a rename within one file system is atomic
/// on POSIX); an existing file keeps its permissions. A symbolic link is followed: its target
/// is written, the link stays a link. A character or block device, a FIFO or a socket is
/// written into as it is (a rename would replace the device node with a file). A directory
/// is an error.
///
/// # Errors
/// Any I/O error, with the temporary file removed; an error naming the kind of file where
/// the target is a directory.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let target = resolve_links(path)?;
    let existing = match std::fs::metadata(&target) {
        Ok(meta) => Some(meta),
        Err(e) if e.kind() == io::ErrorKind::NotFound => None,
        Err(e) => return Err(e),
    };
    if let Some(meta) = &existing {
        if meta.is_dir() {
            return Err(io::Error::new(
                io::ErrorKind::IsADirectory,
                format!("{} is a directory, not a file", target.display()),
            ));
        }
        if !meta.is_file() {
            // A device, FIFO or socket: write into it.
            let mut file = std::fs::OpenOptions::new().write(true).open(&target)?;
            file.write_all(bytes)?;
            return file.flush();
        }
    }
    let dir = match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = target
        .file_name()
        .map_or_else(|| "out".into(), |n| n.to_string_lossy().into_owned());
    let tmp = dir.join(format!(
        ".{name}.tmp.{}.{}",
        std::process::id(),
        TEMPORARIES.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)?;
        file.write_all(bytes)?;
        if let Some(meta) = &existing {
            file.set_permissions(meta.permissions())?;
        }
        file.sync_all()?;
        std::fs::rename(&tmp, &target)?;
        // Make the rename itself durable (best effort: not every platform opens directories).
        if let Ok(d) = std::fs::File::open(&dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("fsio-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn writes_and_replaces_a_regular_file_leaving_no_temporary() {
        let dir = scratch("regular");
        let path = dir.join("a.txt");
        atomic_write(&path, b"one").unwrap();
        atomic_write(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(names.len(), 1);
    }

    #[cfg(unix)]
    #[test]
    fn a_symbolic_link_is_written_through_and_stays_a_link() {
        let dir = scratch("link");
        let target = dir.join("target.txt");
        std::fs::write(&target, b"old").unwrap();
        let link = dir.join("link.txt");
        std::os::unix::fs::symlink("target.txt", &link).unwrap();
        atomic_write(&link, b"new").unwrap();
        assert!(
            std::fs::symlink_metadata(&link)
                .unwrap()
                .file_type()
                .is_symlink()
        );
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
        // A dangling link creates its target.
        let dangling = dir.join("dangling");
        std::os::unix::fs::symlink(dir.join("made.txt"), &dangling).unwrap();
        atomic_write(&dangling, b"made").unwrap();
        assert_eq!(std::fs::read(dir.join("made.txt")).unwrap(), b"made");
        // A loop is an error, not a hang.
        std::os::unix::fs::symlink(dir.join("loop_b"), dir.join("loop_a")).unwrap();
        std::os::unix::fs::symlink(dir.join("loop_a"), dir.join("loop_b")).unwrap();
        assert!(atomic_write(&dir.join("loop_a"), b"x").is_err());
    }

    #[cfg(unix)]
    #[test]
    fn a_device_is_written_into_never_replaced() {
        use std::os::unix::fs::FileTypeExt;
        let null = Path::new("/dev/null");
        atomic_write(null, b"discarded").unwrap();
        assert!(
            std::fs::metadata(null)
                .unwrap()
                .file_type()
                .is_char_device()
        );
        if Path::new("/dev/full").exists() {
            let err = atomic_write(Path::new("/dev/full"), b"no room").unwrap_err();
            assert_eq!(err.kind(), io::ErrorKind::StorageFull, "{err}");
            let meta = std::fs::metadata("/dev/full").unwrap();
            assert!(meta.file_type().is_char_device());
        }
    }

    #[test]
    fn a_directory_is_an_error_naming_it() {
        let dir = scratch("dir");
        let err = atomic_write(&dir, b"x").unwrap_err();
        assert!(err.to_string().contains("is a directory"), "{err}");
    }

    #[cfg(unix)]
    #[test]
    fn permissions_of_the_replaced_file_are_kept() {
        use std::os::unix::fs::PermissionsExt;
        let dir = scratch("mode");
        let path = dir.join("m.txt");
        std::fs::write(&path, b"a").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o640)).unwrap();
        atomic_write(&path, b"b").unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o640);
    }
}
