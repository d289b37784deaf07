//! The shipped models: trained checkpoints in the repository's `models/` folder, named by
//! what they were trained for (`eth`, `hotel`, `univ`, `zara1`, `zara2` at K=6, the same
//! with `-k6-min` for the best-of-6 models and `-k20` for the best-of-20 models, and `sim`),
//! so that a user can predict without training. `models/README.md` says how each was made
//! and what it scores; `models/SHA256SUMS` holds each file's digest.

use std::path::{Path, PathBuf};

/// The environment variable naming another folder of shipped models.
pub const MODELS_ENV: &str = "RANKFORMER_MODELS";

/// The file extension of a model.
const EXTENSION: &str = "safetensors";

/// The folder of shipped models: `$RANKFORMER_MODELS` when set, else the `models/` folder
/// of the source tree this crate was built from.
pub fn models_dir() -> PathBuf {
    match std::env::var_os(MODELS_ENV) {
        Some(dir) => PathBuf::from(dir),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models"),
    }
}

/// The names of the models in `dir` (files `<name>.safetensors`), sorted; none when the
/// folder cannot be read.
pub fn names_in(dir: &Path) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut names: Vec<String> = entries
        .filter_map(Result::ok)
        .filter_map(|e| {
            let path = e.path();
            if path.extension()? != EXTENSION || !path.is_file() {
                return None;
            }
            Some(path.file_stem()?.to_str()?.to_string())
        })
        .collect();
    names.sort();
    names
}

/// Why a model name could not be resolved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownModel {
    /// The name asked for.
    pub name: String,
    /// The folder searched.
    pub dir: PathBuf,
    /// The names it holds.
    pub known: Vec<String>,
}

impl std::fmt::Display for UnknownModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "no model `{}`: not a file, and {} holds ",
            self.name,
            self.dir.display()
        )?;
        if self.known.is_empty() {
            write!(f, "no models (set {MODELS_ENV} to the folder that does)")
        } else {
            write!(f, "{}", self.known.join(", "))
        }
    }
}

impl std::error::Error for UnknownModel {}

/// The checkpoint file `model` names: the file itself when `model` is a path to one (or
/// looks like a path: it holds a separator or ends in `.safetensors`), else
/// `<models_dir()>/<model>.safetensors`.
///
/// ```
/// let path = rankformer::shipped::resolve("zara1").unwrap();
/// assert!(path.ends_with("models/zara1.safetensors"));
/// assert_eq!(
///     rankformer::shipped::resolve("runs/a/best.safetensors").unwrap(),
///     std::path::PathBuf::from("runs/a/best.safetensors"),
/// );
/// assert!(rankformer::shipped::resolve("no-such-model").is_err());
/// ```
///
/// # Errors
/// [`UnknownModel`] (listing the models there are) when `model` is a plain name that is no
/// file here and no shipped model.
pub fn resolve(model: &str) -> Result<PathBuf, UnknownModel> {
    resolve_in(model, &models_dir())
}

/// [`resolve`] against the models in `dir`.
///
/// # Errors
/// As [`resolve`].
pub fn resolve_in(model: &str, dir: &Path) -> Result<PathBuf, UnknownModel> {
    let as_path = Path::new(model);
    let looks_like_path = model.contains(std::path::MAIN_SEPARATOR)
        || model.contains('/')
        || as_path.extension().is_some_and(|e| e == EXTENSION);
    if looks_like_path || as_path.is_file() {
        return Ok(as_path.to_path_buf());
    }
    let shipped = dir.join(format!("{model}.{EXTENSION}"));
    if shipped.is_file() {
        return Ok(shipped);
    }
    Err(UnknownModel {
        name: model.to_string(),
        dir: dir.to_path_buf(),
        known: names_in(dir),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_resolve_in_the_folder_and_paths_stay_paths() {
        let dir = std::env::temp_dir().join(format!("rankformer-shipped-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("alpha.safetensors"), b"x").unwrap();
        std::fs::write(dir.join("notes.txt"), b"x").unwrap();
        assert_eq!(names_in(&dir), ["alpha"]);
        assert_eq!(
            resolve_in("alpha", &dir).unwrap(),
            dir.join("alpha.safetensors")
        );
        assert_eq!(
            resolve_in("x/alpha.safetensors", &dir).unwrap(),
            PathBuf::from("x/alpha.safetensors")
        );
        let err = resolve_in("beta", &dir).unwrap_err();
        assert_eq!(err.known, ["alpha"]);
        let text = err.to_string();
        assert!(text.contains("`beta`") && text.contains("alpha"), "{text}");
        let empty = resolve_in("beta", &dir.join("none"))
            .unwrap_err()
            .to_string();
        assert!(empty.contains(MODELS_ENV), "{empty}");
    }
}
