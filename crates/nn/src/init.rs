//! Seeded weight initialisation.

use autograd::{Float, Tensor};
use rand::Rng;

/// How a weight matrix `[fan_out, fan_in]` is initialised.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    /// Xavier/Glorot uniform: `U(−a, a)`, `a = gain·sqrt(6 / (fan_in + fan_out))`.
    XavierUniform {
        /// Gain (1 for linear or tanh layers).
        gain: f64,
    },
    /// Kaiming/He uniform for ReLU: `U(−a, a)`, `a = sqrt(6 / fan_in)`.
    KaimingUniform,
    /// PyTorch's `nn.Linear` default: `U(−1/sqrt(fan_in), 1/sqrt(fan_in))`.
    TorchDefault,
    /// Normal with the given standard deviation.
    Normal {
        /// Standard deviation.
        std: f64,
    },
}

impl Init {
    /// Draws a tensor of `shape` whose last dimension is `fan_in` and whose product of the
    /// other dimensions is `fan_out`.
    pub fn sample<T: Float, R: Rng + ?Sized>(self, shape: &[usize], rng: &mut R) -> Tensor<T> {
        let fan_in = *shape.last().unwrap_or(&1) as f64;
        let fan_out = (shape.iter().product::<usize>() as f64 / fan_in.max(1.0)).max(1.0);
        match self {
            Init::XavierUniform { gain } => {
                let a = gain * (6.0 / (fan_in + fan_out)).sqrt();
                Tensor::rand_uniform(shape, -a, a, rng)
            }
            Init::KaimingUniform => {
                let a = (6.0 / fan_in.max(1.0)).sqrt();
                Tensor::rand_uniform(shape, -a, a, rng)
            }
            Init::TorchDefault => {
                let a = 1.0 / fan_in.max(1.0).sqrt();
                Tensor::rand_uniform(shape, -a, a, rng)
            }
            Init::Normal { std } => Tensor::randn(shape, std, rng),
        }
    }
}
