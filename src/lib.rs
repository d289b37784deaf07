//! Shared support for the workspace's top-level test suites (`tests/`) and benchmarks
//! (`benches/`): proptest strategies for shapes and values, and a gradient-check assertion.

use autograd::Tensor;
use autograd::Var;
use autograd::gradcheck::{GradCheckConfig, check_gradients};
use proptest::prelude::*;
use proptest::test_runner::TestCaseError;

/// A shape of rank `ranks` with dimensions in `1..=max_dim`.
pub fn shape(
    ranks: std::ops::RangeInclusive<usize>,
    max_dim: usize,
) -> impl Strategy<Value = Vec<usize>> {
    prop::collection::vec(1..=max_dim, ranks)
}

/// Two shapes that broadcast together under NumPy rules: a full shape and a copy with some
/// dimensions set to 1 and possibly leading dimensions dropped, in either order.
pub fn broadcast_pair() -> impl Strategy<Value = (Vec<usize>, Vec<usize>)> {
    shape(1..=4, 4)
        .prop_flat_map(|full| {
            let rank = full.len();
            (
                Just(full),
                prop::collection::vec(any::<bool>(), rank),
                0..rank,
                any::<bool>(),
            )
        })
        .prop_map(|(full, ones, drop, swap)| {
            let other: Vec<usize> = full
                .iter()
                .zip(&ones)
                .skip(drop)
                .map(|(&d, &one)| if one { 1 } else { d })
                .collect();
            if swap { (other, full) } else { (full, other) }
        })
}

/// A tensor of the given shape with values uniform in `low..high`.
pub fn tensor_in(shape: Vec<usize>, low: f64, high: f64) -> impl Strategy<Value = Tensor<f64>> {
    let n: usize = shape.iter().product();
    prop::collection::vec(low..high, n).prop_map(move |v| Tensor::from_vec(v, &shape))
}

/// A tensor whose values have magnitude in `min..max` and random signs (away from zero, for
/// ops with a kink or pole at zero).
pub fn tensor_away_from_zero(
    shape: Vec<usize>,
    min: f64,
    max: f64,
) -> impl Strategy<Value = Tensor<f64>> {
    let n: usize = shape.iter().product();
    prop::collection::vec((min..max, any::<bool>()), n).prop_map(move |v| {
        Tensor::from_vec(
            v.into_iter()
                .map(|(m, neg)| if neg { -m } else { m })
                .collect(),
            &shape,
        )
    })
}

/// A tensor whose values are pairwise at least `0.1` apart (a shuffled lattice plus jitter
/// below 0.05), so max/min have a unique winner well beyond any finite-difference step.
pub fn tensor_distinct(shape: Vec<usize>) -> impl Strategy<Value = Tensor<f64>> {
    let n: usize = shape.iter().product();
    (
        Just((0..n).collect::<Vec<usize>>()).prop_shuffle(),
        prop::collection::vec(0.0..0.05f64, n),
    )
        .prop_map(move |(perm, jitter)| {
            let v = perm
                .iter()
                .zip(jitter)
                .map(|(&p, j)| (p as f64 - n as f64 / 2.0) * 0.15 + j)
                .collect();
            Tensor::from_vec(v, &shape)
        })
}

/// Runs the finite-difference check with default settings, turning a failure into a
/// proptest failure that names the worst element.
pub fn gradcheck<F>(f: F, inputs: &[Tensor<f64>]) -> Result<(), TestCaseError>
where
    F: Fn(&[Var<f64>]) -> Var<f64>,
{
    gradcheck_with(f, inputs, &GradCheckConfig::default())
}

/// As [`gradcheck`] with explicit settings.
pub fn gradcheck_with<F>(
    f: F,
    inputs: &[Tensor<f64>],
    config: &GradCheckConfig,
) -> Result<(), TestCaseError>
where
    F: Fn(&[Var<f64>]) -> Var<f64>,
{
    match check_gradients(f, inputs, config) {
        Ok(report) if report.checked > 0 || inputs.iter().all(|t| t.numel() == 0) => Ok(()),
        Ok(_) => Err(TestCaseError::fail("gradient check compared no elements")),
        Err(e) => Err(TestCaseError::fail(e.to_string())),
    }
}
