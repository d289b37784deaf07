//! Inverted dropout, active only in training mode.

use autograd::{Float, Tensor, Var};
use rand::RngExt;

use crate::params::Binding;

/// Zeroes each element with probability `p` and scales the rest by `1/(1−p)` when the binding
/// is in training mode; the identity otherwise. Masks come from the binding's seeded
/// generator, so a pass is reproducible from its seed.
///
/// # Panics
/// If `p` is not in `[0, 1)`.
#[track_caller]
pub fn dropout<T: Float>(p: &Binding<T>, x: &Var<T>, rate: f64) -> Var<T> {
    assert!(
        (0.0..1.0).contains(&rate),
        "dropout: rate {rate} is not in [0, 1)"
    );
    if !p.training() || rate == 0.0 {
        return x.clone();
    }
    let keep = T::from_f64(1.0 / (1.0 - rate));
    let mut rng = p.rng();
    let mask = Tensor::from_fn(x.shape(), |_| {
        if rng.random::<f64>() < rate {
            T::ZERO
        } else {
            keep
        }
    });
    x.mul(&p.constant(mask))
}
