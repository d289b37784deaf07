//! Parameters on disk as safetensors (`safetensors.torch.load_file` opens them), with the
//! model's configuration in the file's metadata.

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

use autograd::Tensor;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::fs::atomic_write;
use crate::params::ParamStore;

/// Why weights could not be saved or loaded.
#[derive(Debug)]
pub enum WeightsError {
    /// Reading or writing the file failed.
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not valid safetensors, or holds a tensor that is not f32.
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The file's tensors do not match the model's parameters.
    Mismatch {
        /// The file.
        path: PathBuf,
        /// Parameters of the model absent from the file.
        missing: Vec<String>,
        /// Tensors in the file the model does not have.
        unexpected: Vec<String>,
        /// `(name, model shape, file shape)` for tensors whose shapes differ.
        misshaped: Vec<(String, Vec<usize>, Vec<usize>)>,
    },
}

impl fmt::Display for WeightsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io { path, source } => write!(f, "{}: {source}", path.display()),
            Self::Format { path, message } => {
                write!(f, "{}: not a valid weights file: {message}", path.display())
            }
            Self::Mismatch {
                path,
                missing,
                unexpected,
                misshaped,
            } => {
                write!(f, "{}: weights do not match the model", path.display())?;
                if !missing.is_empty() {
                    write!(f, "; missing: {}", missing.join(", "))?;
                }
                if !unexpected.is_empty() {
                    write!(f, "; unexpected: {}", unexpected.join(", "))?;
                }
                if !misshaped.is_empty() {
                    let list: Vec<String> = misshaped
                        .iter()
                        .map(|(n, want, got)| format!("{n} (model {want:?}, file {got:?})"))
                        .collect();
                    write!(f, "; mis-shaped: {}", list.join(", "))?;
                }
                Ok(())
            }
        }
    }
}

impl std::error::Error for WeightsError {}

/// Saves every parameter under its name, with `metadata` (e.g. the model config as JSON)
/// in the header. The write is atomic.
///
/// # Errors
/// [`WeightsError::Io`] if the file cannot be written.
pub fn save_safetensors(
    store: &ParamStore<f32>,
    path: &Path,
    metadata: &BTreeMap<String, String>,
) -> Result<(), WeightsError> {
    let named: Vec<(&str, &Tensor<f32>)> =
        store.iter().map(|p| (p.name.as_str(), &p.value)).collect();
    save_tensors(&named, path, metadata)
}

/// How a file stores its tensors' values. Every value is read back as f32.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stored {
    /// IEEE single precision: the weights exactly (checkpoints).
    F32,
    /// IEEE half precision, rounded to nearest even: half the bytes, about three significant
    /// digits (the shipped models). A value beyond f16's range is an error, not infinity.
    F16,
}

/// Saves named f32 tensors with `metadata` in the header, atomically (temp file + rename):
/// the file on disk is always either the old one or the whole new one.
///
/// # Errors
/// [`WeightsError::Io`] if the file cannot be written.
pub fn save_tensors(
    tensors: &[(&str, &Tensor<f32>)],
    path: &Path,
    metadata: &BTreeMap<String, String>,
) -> Result<(), WeightsError> {
    save_tensors_as(tensors, path, metadata, Stored::F32)
}

/// [`save_tensors`] with the values stored as `stored`.
///
/// # Errors
/// [`WeightsError::Io`] if the file cannot be written; [`WeightsError::Format`] naming the
/// tensor and flat index of a value that `stored` cannot hold (beyond f16's ±65504).
pub fn save_tensors_as(
    tensors: &[(&str, &Tensor<f32>)],
    path: &Path,
    metadata: &BTreeMap<String, String>,
    stored: Stored,
) -> Result<(), WeightsError> {
    let mut bytes: Vec<(String, Vec<u8>, Vec<usize>)> = Vec::with_capacity(tensors.len());
    for (name, value) in tensors {
        let raw = match stored {
            Stored::F32 => value.data().iter().flat_map(|x| x.to_le_bytes()).collect(),
            Stored::F16 => half_bytes(value.data()).map_err(|at| WeightsError::Format {
                path: path.to_path_buf(),
                message: format!(
                    "tensor `{name}` holds {} at flat index {at}, beyond half precision's range",
                    value.data()[at]
                ),
            })?,
        };
        bytes.push((name.to_string(), raw, value.shape().to_vec()));
    }
    let dtype = match stored {
        Stored::F32 => Dtype::F32,
        Stored::F16 => Dtype::F16,
    };
    let views: Vec<(String, TensorView<'_>)> = bytes
        .iter()
        .map(|(name, raw, shape)| {
            let view =
                TensorView::new(dtype, shape.clone(), raw).expect("sizes agree by construction");
            (name.clone(), view)
        })
        .collect();
    let meta: HashMap<String, String> = metadata.clone().into_iter().collect();
    let buffer = safetensors::serialize(views, Some(meta)).map_err(|e| WeightsError::Format {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let buffer = with_sorted_header(buffer);
    atomic_write(path, &buffer).map_err(|source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// The little-endian f16 bytes of `values` (rounded to nearest even), or the index of the
/// first value that is not finite in f16.
fn half_bytes(values: &[f32]) -> Result<Vec<u8>, usize> {
    let mut raw = Vec::with_capacity(values.len() * 2);
    for (i, &v) in values.iter().enumerate() {
        let h = half::f16::from_f32(v);
        if !h.is_finite() {
            return Err(i);
        }
        raw.extend_from_slice(&h.to_le_bytes());
    }
    Ok(raw)
}

/// `safetensors::serialize` takes the metadata as a `HashMap`, whose iteration order changes
/// from one process to the next, so the same weights could give different bytes. This
/// rewrites the header (same length, padded with spaces as the format allows) with every
/// object's keys sorted: the same tensors and metadata always give the same file.
fn with_sorted_header(mut buffer: Vec<u8>) -> Vec<u8> {
    fn sorted(value: serde_json::Value) -> serde_json::Value {
        match value {
            serde_json::Value::Object(map) => {
                let ordered: BTreeMap<String, serde_json::Value> =
                    map.into_iter().map(|(k, v)| (k, sorted(v))).collect();
                serde_json::Value::Object(ordered.into_iter().collect())
            }
            other => other,
        }
    }
    let len = u64::from_le_bytes(buffer[..8].try_into().expect("8-byte length")) as usize;
    let header: serde_json::Value =
        serde_json::from_slice(&buffer[8..8 + len]).expect("safetensors writes a JSON header");
    let mut canonical = serde_json::to_vec(&sorted(header)).expect("a JSON value serialises");
    assert!(
        canonical.len() <= len,
        "re-serialised safetensors header grew from {len} to {} bytes",
        canonical.len()
    );
    canonical.resize(len, b' ');
    buffer[8..8 + len].copy_from_slice(&canonical);
    buffer
}

/// Every tensor of a safetensors file (each f32 or f16, read as f32; all finite) and its
/// metadata.
///
/// # Errors
/// [`WeightsError::Io`] or [`WeightsError::Format`] naming the file and, for bad values,
/// the tensor and flat index.
pub fn read_tensors(path: &Path) -> Result<TensorFile, WeightsError> {
    let bytes = read(path)?;
    let file = SafeTensors::deserialize(&bytes).map_err(|e| format_error(path, e))?;
    let metadata = metadata_of(path, &bytes)?;
    let mut tensors = BTreeMap::new();
    for (name, view) in file.tensors() {
        let values: Vec<f32> = match view.dtype() {
            Dtype::F32 => view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            Dtype::F16 => view
                .data()
                .chunks_exact(2)
                .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect(),
            other => {
                return Err(WeightsError::Format {
                    path: path.to_path_buf(),
                    message: format!("tensor `{name}` is {other:?}, expected F32 or F16"),
                });
            }
        };
        if let Some(bad) = values.iter().position(|v| !v.is_finite()) {
            return Err(WeightsError::Format {
                path: path.to_path_buf(),
                message: format!("tensor `{name}` holds a non-finite value at flat index {bad}"),
            });
        }
        tensors.insert(name, Tensor::from_vec(values, view.shape()));
    }
    Ok(TensorFile { tensors, metadata })
}

/// The contents of a safetensors file.
#[derive(Clone, Debug)]
pub struct TensorFile {
    /// Tensors by name.
    pub tensors: BTreeMap<String, Tensor<f32>>,
    /// Header metadata.
    pub metadata: BTreeMap<String, String>,
}

/// The metadata of a safetensors file.
///
/// # Errors
/// [`WeightsError::Io`] or [`WeightsError::Format`].
pub fn read_metadata(path: &Path) -> Result<BTreeMap<String, String>, WeightsError> {
    metadata_of(path, &read(path)?)
}

/// The header metadata of a file's bytes.
fn metadata_of(path: &Path, bytes: &[u8]) -> Result<BTreeMap<String, String>, WeightsError> {
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| format_error(path, e))?;
    Ok(meta
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect())
}

/// Loads the file into `store`, replacing every parameter, and returns the file's metadata.
/// Nothing is changed unless the file matches the model exactly.
///
/// # Errors
/// [`WeightsError::Mismatch`] listing every missing, unexpected and mis-shaped name;
/// [`WeightsError::Io`] or [`WeightsError::Format`] for unreadable files.
pub fn load_safetensors(
    store: &mut ParamStore<f32>,
    path: &Path,
) -> Result<BTreeMap<String, String>, WeightsError> {
    let file = read_tensors(path)?;
    load_params(store, &file.tensors, path)?;
    Ok(file.metadata)
}

/// Replaces every parameter of `store` with the tensor of the same name in `tensors`
/// (every tensor must be a parameter). Nothing changes unless names and shapes match
/// exactly.
///
/// # Errors
/// [`WeightsError::Mismatch`] listing every missing, unexpected and mis-shaped name (`path`
/// is the file they came from).
pub fn load_params(
    store: &mut ParamStore<f32>,
    tensors: &BTreeMap<String, Tensor<f32>>,
    path: &Path,
) -> Result<(), WeightsError> {
    let mut missing = Vec::new();
    let mut misshaped = Vec::new();
    for p in store.iter() {
        match tensors.get(&p.name) {
            None => missing.push(p.name.clone()),
            Some(t) if t.shape() != p.value.shape() => {
                misshaped.push((p.name.clone(), p.value.shape().to_vec(), t.shape().to_vec()))
            }
            Some(_) => {}
        }
    }
    let unexpected: Vec<String> = tensors
        .keys()
        .filter(|n| store.id(n).is_none())
        .cloned()
        .collect();
    if !(missing.is_empty() && unexpected.is_empty() && misshaped.is_empty()) {
        return Err(WeightsError::Mismatch {
            path: path.to_path_buf(),
            missing,
            unexpected,
            misshaped,
        });
    }
    for p in store.iter_mut() {
        p.value = tensors[&p.name].clone();
    }
    Ok(())
}

/// The bytes of a weights file. Only a regular file (or a link to one) is read: a device
/// such as `/dev/zero` or a pipe has no end to read to and is refused before any read.
fn read(path: &Path) -> Result<Vec<u8>, WeightsError> {
    let io = |source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    };
    if !std::fs::metadata(path).map_err(io)?.is_file() {
        return Err(WeightsError::Format {
            path: path.to_path_buf(),
            message: "not a regular file (a directory, a device or a pipe); a checkpoint is a \
                      safetensors file"
                .into(),
        });
    }
    std::fs::read(path).map_err(io)
}

fn format_error(path: &Path, e: safetensors::SafeTensorError) -> WeightsError {
    WeightsError::Format {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}
