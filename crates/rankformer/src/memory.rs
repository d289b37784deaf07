//! What one batch costs in memory, estimated before it runs. A config can describe a model
//! within [`crate::MAX_PARAMETERS`] whose activations still cannot be held (a huge `ffn`, a
//! batch of every window of a split with no agent cap): without this check the first step
//! ends in the allocator's abort or the kernel's OOM killer, with no word of which field is
//! to blame. The estimate is an upper one (it counts every activation of the forward pass as
//! kept, a quarter again for the gradients alive at once when training, half when only
//! predicting; measured against peak RSS in `docs/training.md`); a batch is refused only
//! when that estimate exceeds the memory the machine says is available.

use crate::config::{Architecture, DecoderKind, ModelConfig};
use trajdata::window::Window;

/// The costliest batch a run can form: the `windows` windows with the most agents, their
/// agents, pairs of agents and targets summed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BatchShape {
    /// Windows in one batch.
    pub windows: usize,
    /// Agents of those windows, summed (after the training cap on context agents).
    pub agents: usize,
    /// Ordered pairs of agents within a window (what spatial attention scores), summed.
    pub pairs: usize,
    /// Targets (decoded agents), summed.
    pub targets: usize,
}

impl BatchShape {
    /// The costliest batch of `batch_scenes` windows from `windows`, with the training cap
    /// `max_agents` on context agents (targets are never dropped, as in
    /// [`trajdata::batch::batch`]); `None` for evaluation, which keeps every agent.
    pub fn of(windows: &[Window], batch_scenes: usize, max_agents: Option<usize>) -> Self {
        let mut sizes: Vec<(usize, usize)> = windows
            .iter()
            .map(|w| {
                let targets = w.targets().count();
                let agents =
                    max_agents.map_or(w.agents.len(), |cap| w.agents.len().min(cap.max(targets)));
                (agents, targets)
            })
            .collect();
        sizes.sort_unstable_by(|a, b| b.cmp(a));
        sizes.truncate(batch_scenes);
        Self {
            windows: sizes.len(),
            agents: sizes.iter().map(|s| s.0).sum(),
            pairs: sizes.iter().map(|s| s.0 * s.0).sum(),
            targets: sizes.iter().map(|s| s.1).sum(),
        }
    }
}

/// Whether the batch is trained on (activations kept for the backward pass, gradients and
/// optimiser state) or only predicted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pass {
    /// Forward, backward and AdamW.
    Train,
    /// Forward only.
    Predict,
}

/// Activations of one attention block on `tokens` queries scoring `scores` query–key pairs
/// in all: layer norms, Q/K/V, scores and probabilities per head, the output projection, the
/// FFN's hidden layer, and the residuals.
fn block(tokens: f64, scores: f64, cfg: &ModelConfig) -> f64 {
    let (d, f, h) = (cfg.d_model as f64, cfg.ffn as f64, cfg.heads as f64);
    tokens * (10.0 * d + f) + 2.0 * h * scores
}

/// Cross-attention's extra: Q, its output and the scores per head over `keys` memory tokens,
/// plus the memory's keys and values.
fn cross(tokens: f64, keys: f64, memory: f64, cfg: &ModelConfig) -> f64 {
    let (d, h) = (cfg.d_model as f64, cfg.heads as f64);
    tokens * (4.0 * d + 2.0 * h * keys) + memory * 2.0 * d
}

/// Spatial attention's relative-state bias MLP, evaluated on every pair of agents at every
/// observed frame.
fn spatial_bias(pairs: f64, cfg: &ModelConfig) -> f64 {
    pairs * (7.0 + 2.0 * cfg.bias_hidden as f64 + cfg.heads as f64)
}

/// The `f32` values one forward pass over a batch of `shape` creates (an upper estimate).
pub fn activation_values(cfg: &ModelConfig, shape: BatchShape) -> f64 {
    let (m, pairs) = (shape.targets as f64, shape.pairs as f64);
    let (t, p, k, d) = (
        cfg.obs as f64,
        cfg.pred as f64,
        cfg.k as f64,
        cfg.d_model as f64,
    );
    let f = cfg.ffn as f64;
    let tokens = shape.agents as f64 * t;
    if cfg.architecture == Architecture::OwnMlp {
        let width = t * 8.0;
        return m * (width + 6.0 * f + 4.0 * k * p + 2.0 * k);
    }
    let input = tokens * (7.0 + 3.0 * d);
    let temporal = block(tokens, tokens * t, cfg);
    // Spatial attention: each token has as many keys as its window has agents.
    let spatial = if cfg.spatial {
        block(tokens, pairs * t, cfg) + spatial_bias(pairs * t, cfg)
    } else {
        0.0
    };
    let encoder = cfg.enc_layers as f64 * (temporal + spatial);
    let memory_len = t + cfg.neighbours as f64;
    let memory = m * memory_len * d + m * cfg.neighbours as f64 * 4.0 * d;
    let (queries, self_keys) = match cfg.decoder {
        DecoderKind::Steps => (m * k * p, p),
        DecoderKind::Modes => (m * k, k),
    };
    // The steps decoder repeats each agent's memory for each of its modes.
    let memory_tokens = match cfg.decoder {
        DecoderKind::Steps => m * k * memory_len,
        DecoderKind::Modes => m * memory_len,
    };
    let decoder_block =
        block(queries, queries * self_keys, cfg) + cross(queries, memory_len, memory_tokens, cfg);
    let decoder = cfg.dec_layers as f64 * decoder_block;
    let head = match cfg.decoder {
        DecoderKind::Steps => queries * (2.0 * d + 4.0),
        DecoderKind::Modes => queries * (2.0 * f + 4.0 * p),
    };
    let ranker = temporal + spatial + block(m * k, m * k * k, cfg) + m * k * 4.0 * d;
    input + encoder + memory + decoder + head + ranker
}

/// Bytes one batch of `shape` needs: its activations (and a quarter again when training, for
/// the gradients alive at once during the backward pass), and for training the weights with their gradients, AdamW's two moments, a
/// weight average and the best checkpoint's copy.
pub fn batch_bytes(cfg: &ModelConfig, shape: BatchShape, parameters: usize, pass: Pass) -> f64 {
    let values = activation_values(cfg, shape);
    let f32_bytes = 4.0;
    match pass {
        Pass::Train => f32_bytes * (1.25 * values + 6.0 * parameters as f64),
        // Without a tape a layer's inputs are freed once it has run: half the values is
        // still an upper estimate (a 530-window validation batch: 0.9 GiB estimated, the whole
        // process peaked at 0.6 GiB; docs/training.md).
        Pass::Predict => f32_bytes * (0.5 * values + parameters as f64),
    }
}

/// The memory this process may still take, in bytes: the smaller of Linux's `MemAvailable`
/// and the cgroup's limit less its usage. `None` where neither can be read (then nothing is
/// refused).
pub fn available_bytes() -> Option<f64> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok().and_then(|s| {
        s.lines()
            .find_map(|l| l.strip_prefix("MemAvailable:"))
            .and_then(|v| v.trim().strip_suffix("kB"))
            .and_then(|v| v.trim().parse::<f64>().ok())
            .map(|kib| kib * 1024.0)
    });
    let read = |p: &str| std::fs::read_to_string(p).ok()?.trim().parse::<f64>().ok();
    let cgroup = match (
        read("/sys/fs/cgroup/memory.max"),
        read("/sys/fs/cgroup/memory.current"),
    ) {
        (Some(max), Some(current)) => Some((max - current).max(0.0)),
        _ => None,
    };
    match (meminfo, cgroup) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// Refuses a batch whose estimated memory exceeds `available` bytes, with a message naming
/// what it is (`what`: "a training step", "a validation batch", …), the shape, the fields
/// that size it and both figures.
///
/// # Errors
/// The message above.
pub fn check(
    what: &str,
    cfg: &ModelConfig,
    shape: BatchShape,
    parameters: usize,
    pass: Pass,
    available: Option<f64>,
) -> Result<(), String> {
    let Some(available) = available else {
        return Ok(());
    };
    let need = batch_bytes(cfg, shape, parameters, pass);
    if need <= available {
        return Ok(());
    }
    let gib = |b: f64| b / (1u64 << 30) as f64;
    let batch_field = match pass {
        Pass::Train => "train.batch_scenes, train.max_agents",
        Pass::Predict => "train.eval_batch_scenes",
    };
    Err(format!(
        "{what} of {} windows ({} agents, {} of them targets) would need about {:.1} GiB \
         (estimated from model.d_model = {}, model.ffn = {}, model.k = {}, model.neighbours = {} \
         and {batch_field}), but {:.1} GiB of memory is available; make the batch or the model \
         smaller",
        shape.windows,
        shape.agents,
        shape.targets,
        gib(need),
        cfg.d_model,
        cfg.ffn,
        cfg.k,
        cfg.neighbours,
        gib(available)
    ))
}

/// Refuses to predict `windows` in batches of `batch_scenes` (what `eval`, `predict` and
/// `report` run) when the costliest batch would not fit in the memory available.
///
/// # Errors
/// As [`check`], naming `train.eval_batch_scenes`.
pub fn check_prediction(
    cfg: &ModelConfig,
    windows: &[Window],
    batch_scenes: usize,
) -> Result<(), String> {
    let shape = BatchShape::of(windows, batch_scenes, None);
    let parameters = cfg.parameter_estimate() as usize;
    check(
        "a prediction batch",
        cfg,
        shape,
        parameters,
        Pass::Predict,
        available_bytes(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(windows: usize, agents: usize) -> BatchShape {
        BatchShape {
            windows,
            agents: windows * agents,
            pairs: windows * agents * agents,
            targets: windows * agents,
        }
    }

    #[test]
    fn the_estimate_grows_with_what_sizes_a_batch() {
        let cfg = ModelConfig::default();
        let base = activation_values(&cfg, shape(8, 32));
        assert!(activation_values(&cfg, shape(16, 32)) > 1.9 * base);
        assert!(activation_values(&cfg, shape(8, 64)) > 2.0 * base);
        let wide = ModelConfig {
            ffn: 100 * cfg.ffn,
            ..cfg.clone()
        };
        assert!(activation_values(&wide, shape(8, 32)) > 10.0 * base);
    }

    #[test]
    fn a_batch_beyond_the_memory_is_refused_naming_the_fields() {
        let cfg = ModelConfig {
            ffn: 500_000,
            ..ModelConfig::default()
        };
        let s = shape(8, 32);
        let err = check(
            "a training step",
            &cfg,
            s,
            0,
            Pass::Train,
            Some(8.0 * (1u64 << 30) as f64),
        )
        .expect_err("8 GiB cannot hold it");
        assert!(
            err.contains("model.ffn = 500000") && err.contains("train.batch_scenes"),
            "{err}"
        );
        assert!(
            check(
                "a training step",
                &ModelConfig::default(),
                s,
                500_000,
                Pass::Train,
                Some(8e9)
            )
            .is_ok()
        );
        assert!(check("a training step", &cfg, s, 0, Pass::Train, None).is_ok());
    }

    #[test]
    fn available_memory_is_read_on_linux() {
        if cfg!(target_os = "linux") {
            let b = available_bytes().expect("/proc/meminfo");
            assert!(b > 1e6, "{b}");
        }
    }
}
