//! The attention micro-benchmark behind `rankformer bench attention` and `benches/attention.rs`:
//! the attention core at the shapes the model runs, timed like
//! `../shared/bench/torch_ref/bench_attention.py` times PyTorch, plus this machine's floors.

use std::hint::black_box;
use std::time::Instant;

use autograd::{Tape, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::attention::{AttentionKernel, attention};

/// One benchmark shape: `batch` sequences of length `len`, `heads × head_dim`.
#[derive(Clone, Copy, Debug)]
pub struct AttentionShape {
    /// Name used in reports (`temporal`, `decoder`, `spatial`, `long`).
    pub name: &'static str,
    /// Sequences.
    pub batch: usize,
    /// Sequence length (queries and keys).
    pub len: usize,
    /// Heads.
    pub heads: usize,
    /// Width of a head.
    pub head_dim: usize,
    /// Whether a full `[batch, heads, len, len]` bias is added (and differentiated).
    pub bias: bool,
}

impl AttentionShape {
    /// FLOPs counted as PyTorch's script counts them: `4·B·H·L²·d` forward (QKᵀ and PV),
    /// three times that for forward and backward.
    pub fn flops(&self, pass: Pass) -> f64 {
        let fwd = 4.0 * (self.batch * self.heads * self.len * self.len * self.head_dim) as f64;
        match pass {
            Pass::Forward => fwd,
            Pass::ForwardBackward => 3.0 * fwd,
        }
    }

    /// Bytes that must cross memory at least once: forward reads Q, K, V (and the bias) and
    /// writes O; backward also reads Q, K, V, O, dO (and the bias) and writes dQ, dK, dV (and
    /// dB). f32.
    pub fn bytes(&self, pass: Pass) -> f64 {
        let seq = (self.batch * self.heads * self.len * self.head_dim) as f64;
        let bias = if self.bias {
            (self.batch * self.heads * self.len * self.len) as f64
        } else {
            0.0
        };
        let fwd = 4.0 * (4.0 * seq + bias);
        match pass {
            Pass::Forward => fwd,
            Pass::ForwardBackward => fwd + 4.0 * (8.0 * seq + 2.0 * bias),
        }
    }
}

/// The shapes of the issue and of PyTorch's script.
pub const ATTENTION_SHAPES: [AttentionShape; 4] = [
    AttentionShape {
        name: "temporal",
        batch: 512,
        len: 8,
        heads: 4,
        head_dim: 16,
        bias: false,
    },
    AttentionShape {
        name: "decoder",
        batch: 3072,
        len: 12,
        heads: 4,
        head_dim: 16,
        bias: false,
    },
    AttentionShape {
        name: "spatial",
        batch: 20,
        len: 64,
        heads: 4,
        head_dim: 16,
        bias: true,
    },
    AttentionShape {
        name: "long",
        batch: 8,
        len: 256,
        heads: 4,
        head_dim: 16,
        bias: false,
    },
];

/// Which pass is timed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pass {
    /// Forward on a no-grad tape.
    Forward,
    /// Forward on a recording tape and backward from a given output gradient.
    ForwardBackward,
}

impl Pass {
    /// The name in reports.
    pub fn name(self) -> &'static str {
        match self {
            Pass::Forward => "forward",
            Pass::ForwardBackward => "forward_backward",
        }
    }
}

/// One measurement.
#[derive(Clone, Debug, Serialize)]
pub struct AttentionRecord {
    /// Shape name.
    pub shape: String,
    /// `forward` or `forward_backward`.
    pub pass: String,
    /// Median wall time of one call.
    pub median_us: f64,
    /// FLOPs (PyTorch's count) per second.
    pub gflops: f64,
    /// Time to stream [`AttentionShape::bytes`] at the measured bandwidth.
    pub memory_floor_us: f64,
    /// Time to do the FLOPs at the measured GEMM peak.
    pub compute_floor_us: f64,
    /// The kernel path this machine ran ([`crate::attention::kernel_description`]).
    pub kernels: String,
}

/// Median of `reps` timed calls after `warm` untimed ones, in microseconds.
pub fn median_us(reps: usize, warm: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..warm {
        f();
    }
    let mut times: Vec<f64> = (0..reps.max(1))
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

/// Times one shape and pass with the given kernel, on the layout the model runs (see
/// [`crate::attention`]).
pub fn bench_attention(
    shape: &AttentionShape,
    pass: Pass,
    kernel: AttentionKernel,
    reps: usize,
    floors: &MachineFloors,
) -> AttentionRecord {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let AttentionShape {
        batch,
        len,
        heads,
        head_dim,
        ..
    } = *shape;
    // The layout the model runs: queries `[batch, L, heads · d_head]`, keys and values
    // `[batch, L, 2 · heads · d_head]` as the projections write them.
    let width = heads * head_dim;
    let q = Tensor::<f32>::randn(&[batch, len, width], 1.0, &mut rng);
    let kv = Tensor::<f32>::randn(&[batch, len, 2 * width], 1.0, &mut rng);
    let bias = shape
        .bias
        .then(|| Tensor::<f32>::randn(&[batch, heads, len, len], 1.0, &mut rng));
    let grad_out = Tensor::<f32>::randn(&[batch, len, width], 1.0, &mut rng);
    let run = || {
        let tape = match pass {
            Pass::Forward => Tape::no_grad(),
            Pass::ForwardBackward => Tape::new(),
        };
        let leaves: Vec<Var<f32>> = [&q, &kv]
            .into_iter()
            .chain(bias.as_ref())
            .map(|t| tape.leaf(t.clone()))
            .collect();
        let out = attention(
            kernel,
            &leaves[0],
            &leaves[1],
            heads,
            leaves.get(2),
            None,
            false,
        )
        .out;
        if pass == Pass::ForwardBackward {
            black_box(tape.backward_from(&out, grad_out.clone()));
        }
        black_box(out);
    };
    let median = median_us(reps, 5, run);
    AttentionRecord {
        shape: shape.name.to_string(),
        pass: pass.name().to_string(),
        median_us: median,
        gflops: shape.flops(pass) / median / 1e3,
        memory_floor_us: shape.bytes(pass) / floors.bandwidth_gbs / 1e3,
        compute_floor_us: shape.flops(pass) / floors.gemm_gflops / 1e3,
        kernels: crate::attention::kernel_description(),
    }
}

/// Measured limits of this machine on the current rayon pool.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct MachineFloors {
    /// Memory bandwidth: a 256 MiB buffer copied in parallel chunks (read + write counted).
    pub bandwidth_gbs: f64,
    /// f32 GEMM rate of a 512³ product through the engine.
    pub gemm_gflops: f64,
}

impl MachineFloors {
    /// Measures both limits (about a second).
    pub fn measure() -> Self {
        use rayon::prelude::*;
        let n = 64 << 20;
        let src = vec![1.0f32; n];
        let mut dst = vec![0.0f32; n];
        let copy_us = median_us(9, 2, || {
            dst.par_chunks_mut(1 << 16)
                .zip(src.par_chunks(1 << 16))
                .for_each(|(d, s)| d.copy_from_slice(s));
            black_box(&dst);
        });
        let m = 512;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let a = Tensor::<f32>::randn(&[m, m], 1.0, &mut rng);
        let b = Tensor::<f32>::randn(&[m, m], 1.0, &mut rng);
        let gemm_us = median_us(9, 2, || {
            black_box(autograd::kernels::matmul::matmul(&a, &b, false, false));
        });
        Self {
            bandwidth_gbs: (2 * 4 * n) as f64 / copy_us / 1e3,
            gemm_gflops: (2 * m * m * m) as f64 / gemm_us / 1e3,
        }
    }
}
