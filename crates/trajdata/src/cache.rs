//! An optional on-disk cache of cut windows (bincode), keyed by the bytes of every input file
//! and the settings, so any change to either recomputes.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::DataError;
use crate::window::Window;

/// Bumped whenever the cached layout or the windowing code changes meaning.
const FORMAT_VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
struct CacheFile {
    version: u32,
    key: u64,
    windows: Vec<Window>,
}

/// FNV-1a over a byte stream.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn feed(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }
}

/// The cache key of a set of files and a settings description.
///
/// # Errors
/// [`DataError::Io`] if a file cannot be read.
pub fn cache_key(files: &[PathBuf], settings: &str) -> Result<u64, DataError> {
    let mut h = Fnv::new();
    h.feed(&FORMAT_VERSION.to_le_bytes());
    h.feed(settings.as_bytes());
    for f in files {
        let bytes = std::fs::read(f).map_err(|source| DataError::Io {
            path: f.clone(),
            source,
        })?;
        h.feed(f.to_string_lossy().as_bytes());
        h.feed(&(bytes.len() as u64).to_le_bytes());
        h.feed(&bytes);
    }
    Ok(h.0)
}

/// Windows from `cache` if it holds them for exactly these files and settings; otherwise
/// computes them, stores them (atomically) and returns them. The flag says whether the
/// cache was used. An unreadable, corrupt or stale cache file is recomputed and replaced.
///
/// # Errors
/// Whatever `compute` or reading the input files returns.
pub fn cached_windows(
    cache: &Path,
    files: &[PathBuf],
    settings: &str,
    compute: impl FnOnce() -> Result<Vec<Window>, DataError>,
) -> Result<(Vec<Window>, bool), DataError> {
    let key = cache_key(files, settings)?;
    if cache.is_dir() {
        return Err(DataError::Invalid {
            message: format!(
                "{}: the cache is a directory; give a file path (e.g. {}/windows.bin)",
                cache.display(),
                cache.display()
            ),
        });
    }
    if let Ok(bytes) = std::fs::read(cache)
        && let Ok((file, _)) =
            bincode::serde::decode_from_slice::<CacheFile, _>(&bytes, bincode::config::standard())
        && file.version == FORMAT_VERSION
        && file.key == key
    {
        return Ok((file.windows, true));
    }
    let windows = compute()?;
    let file = CacheFile {
        version: FORMAT_VERSION,
        key,
        windows,
    };
    let bytes = bincode::serde::encode_to_vec(&file, bincode::config::standard()).map_err(|e| {
        DataError::Invalid {
            message: format!("{}: cannot encode the windows: {e}", cache.display()),
        }
    })?;
    write_atomic(cache, &bytes).map_err(|source| DataError::Io {
        path: cache.to_path_buf(),
        source,
    })?;
    Ok((file.windows, false))
}

fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    fsio::atomic_write(path, bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eth_ucy::read_file;
    use crate::window::{WindowConfig, windows};

    #[test]
    fn hits_then_invalidates_on_file_or_settings_change_and_survives_corruption() {
        let dir = std::env::temp_dir().join(format!("trajdata-cache-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("walk.txt");
        let write = |shift: f64| {
            let mut s = String::new();
            for f in 0..25 {
                for a in 1..=2 {
                    s.push_str(&format!("{}\t{a}\t{}\t{a}\n", f * 10, shift + f as f64));
                }
            }
            std::fs::write(&file, s).unwrap();
        };
        write(0.0);
        let cache = dir.join("cache.bin");
        let files = vec![file.clone()];
        let compute = || windows(&[read_file(&file)?], &WindowConfig::default());
        let (a, hit) = cached_windows(&cache, &files, "sgan 8+12", compute).unwrap();
        assert!(!hit);
        let (b, hit) = cached_windows(&cache, &files, "sgan 8+12", compute).unwrap();
        assert!(hit);
        assert_eq!(a, b);
        let (_, hit) = cached_windows(&cache, &files, "strict 8+12", compute).unwrap();
        assert!(!hit, "other settings must not hit");
        write(1.0);
        let (c, hit) = cached_windows(&cache, &files, "strict 8+12", compute).unwrap();
        assert!(!hit, "a changed file must not hit");
        assert_ne!(a, c);
        std::fs::write(&cache, b"garbage").unwrap();
        let (d, hit) = cached_windows(&cache, &files, "strict 8+12", compute).unwrap();
        assert!(!hit);
        assert_eq!(c, d);
    }
}
