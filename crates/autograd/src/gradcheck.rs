//! Finite-difference gradient checking in `f64`.
//!
//! [`check_gradients`] compares the tape's gradient of a function with central differences
//! `(L(x + h) − L(x − h)) / 2h`, element by element. A function with a non-scalar output is
//! reduced with fixed pseudo-random weights, `L = Σ w ⊙ f(x)` with `|w| ∈ [0.5, 1.5)` and
//! random signs, so every output element is checked with a distinct upstream gradient (a
//! plain sum would hide errors: the gradient of `Σ softmax(x)` is zero whatever the rule).
//!
//! An element passes when `|analytic − numeric| ≤ atol + rtol · max(|analytic|, |numeric|)`.
//! With the default step `h = 1e-6`, the truncation error of central differences is
//! `O(h²) ≈ 1e-12` times the third derivative and the rounding error is about
//! `ε·|L|/h ≈ 2e-10·|L|`, so the defaults `atol = 1e-6`, `rtol = 1e-5` leave two orders of
//! magnitude of margin for smooth functions of moderate size while any wrong rule (a
//! missing factor, a wrong sign, a dropped broadcast sum) fails by far more.
//!
//! Non-smooth functions (`relu`, `abs`, `max`) must be checked away from their kinks: the
//! property tests choose inputs at least `1e-3` from a kink, far beyond `h`.

use std::fmt;

use crate::tape::Tape;
use crate::tensor::Tensor;
use crate::var::Var;

/// Settings of a gradient check.
#[derive(Clone, Debug)]
pub struct GradCheckConfig {
    /// Finite-difference step `h`.
    pub step: f64,
    /// Absolute tolerance.
    pub atol: f64,
    /// Relative tolerance.
    pub rtol: f64,
    /// Seed of the output-projection weights.
    pub seed: u64,
    /// Check at most this many elements per input (evenly spaced, always including the first
    /// and last); `None` checks all. Whole-model checks use it to sample parameters.
    pub max_elements_per_input: Option<usize>,
}

impl Default for GradCheckConfig {
    fn default() -> Self {
        Self {
            step: 1e-6,
            atol: 1e-6,
            rtol: 1e-5,
            seed: 0x5eed,
            max_elements_per_input: None,
        }
    }
}

/// One compared element.
#[derive(Clone, Debug, PartialEq)]
pub struct ElementCheck {
    /// Which input (position in the `inputs` slice).
    pub input: usize,
    /// Multi-index of the element inside that input.
    pub index: Vec<usize>,
    /// The tape's gradient.
    pub analytic: f64,
    /// The central-difference estimate.
    pub numeric: f64,
    /// `|analytic − numeric|`.
    pub abs_error: f64,
    /// `abs_error / (atol + rtol · max(|analytic|, |numeric|))`: above 1 is a failure.
    pub score: f64,
}

impl fmt::Display for ElementCheck {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "input {} at {:?}: analytic {:.9e}, numeric {:.9e}, |diff| {:.3e} ({:.2}× tolerance)",
            self.input, self.index, self.analytic, self.numeric, self.abs_error, self.score
        )
    }
}

/// A passed check.
#[derive(Clone, Debug)]
pub struct GradCheckReport {
    /// Elements compared.
    pub checked: usize,
    /// The element closest to failing (`None` if nothing was checked).
    pub worst: Option<ElementCheck>,
}

/// Why a check failed.
#[derive(Clone, Debug)]
pub enum GradCheckError {
    /// Some elements disagree beyond tolerance.
    Mismatch {
        /// The worst element.
        worst: ElementCheck,
        /// How many elements failed.
        failed: usize,
        /// How many were compared.
        checked: usize,
    },
    /// The function's value at the given point is NaN or infinite.
    NonFinite {
        /// Where the value was taken (`"at the input"` or the perturbed element).
        at: String,
    },
}

impl fmt::Display for GradCheckError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Mismatch {
                worst,
                failed,
                checked,
            } => write!(
                f,
                "gradient check failed on {failed} of {checked} elements; worst: {worst}"
            ),
            Self::NonFinite { at } => write!(f, "gradient check: function is not finite {at}"),
        }
    }
}

impl std::error::Error for GradCheckError {}

/// SplitMix64: a tiny deterministic generator for the projection weights.
struct SplitMix(u64);

impl SplitMix {
    fn next_unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Elements to check in an input of `n` elements.
fn sample_elements(n: usize, max: Option<usize>) -> Vec<usize> {
    match max {
        Some(m) if m < n && m >= 2 => (0..m).map(|i| i * (n - 1) / (m - 1)).collect(),
        Some(1) if n > 1 => vec![0],
        _ => (0..n).collect(),
    }
}

/// Unravels a flat row-major index.
fn unravel(mut flat: usize, shape: &[usize]) -> Vec<usize> {
    let mut idx = vec![0; shape.len()];
    for (i, &d) in shape.iter().enumerate().rev() {
        idx[i] = flat % d;
        flat /= d;
    }
    idx
}

/// Checks the tape's gradient of `f` with respect to every input against central differences.
///
/// `f` receives the inputs as leaves on a fresh tape and may return any shape. It is called
/// `1 + 2·(checked elements)` times, on no-grad tapes except the first.
///
/// # Errors
/// [`GradCheckError::Mismatch`] naming the worst element when any element is out of
/// tolerance; [`GradCheckError::NonFinite`] when the function is not finite.
pub fn check_gradients<F>(
    f: F,
    inputs: &[Tensor<f64>],
    config: &GradCheckConfig,
) -> Result<GradCheckReport, GradCheckError>
where
    F: Fn(&[Var<f64>]) -> Var<f64>,
{
    let tape = Tape::new();
    let leaves: Vec<Var<f64>> = inputs.iter().map(|x| tape.leaf(x.clone())).collect();
    let out = f(&leaves);
    let mut rng = SplitMix(config.seed);
    let weights = Tensor::from_fn(out.shape(), |_| {
        let magnitude = 0.5 + rng.next_unit();
        if rng.next_unit() < 0.5 {
            -magnitude
        } else {
            magnitude
        }
    });
    let project = |out: &Var<f64>| -> f64 {
        out.value()
            .data()
            .iter()
            .zip(weights.data())
            .map(|(a, w)| a * w)
            .sum()
    };
    if !project(&out).is_finite() {
        return Err(GradCheckError::NonFinite {
            at: "at the input".into(),
        });
    }
    let loss = out.mul(&tape.constant(weights.clone())).sum_all();
    let grads = tape.backward(&loss);

    let mut worst: Option<ElementCheck> = None;
    let (mut checked, mut failed) = (0, 0);
    for (i, x) in inputs.iter().enumerate() {
        let analytic = grads.get_or_zeros(&leaves[i]);
        for j in sample_elements(x.numel(), config.max_elements_per_input) {
            let eval = |delta: f64| -> f64 {
                let probe = Tape::no_grad();
                let vars: Vec<Var<f64>> = inputs
                    .iter()
                    .enumerate()
                    .map(|(k, t)| {
                        let mut t = t.clone();
                        if k == i {
                            t.data_mut()[j] += delta;
                        }
                        probe.constant(t)
                    })
                    .collect();
                project(&f(&vars))
            };
            let (plus, minus) = (eval(config.step), eval(-config.step));
            if !(plus.is_finite() && minus.is_finite()) {
                return Err(GradCheckError::NonFinite {
                    at: format!("near input {i} at {:?}", unravel(j, x.shape())),
                });
            }
            let numeric = (plus - minus) / (2.0 * config.step);
            let a = analytic.data()[j];
            let abs_error = (a - numeric).abs();
            let score = abs_error / (config.atol + config.rtol * a.abs().max(numeric.abs()));
            checked += 1;
            if score > 1.0 || score.is_nan() {
                failed += 1;
            }
            if worst
                .as_ref()
                .is_none_or(|w| score > w.score || score.is_nan())
            {
                worst = Some(ElementCheck {
                    input: i,
                    index: unravel(j, x.shape()),
                    analytic: a,
                    numeric,
                    abs_error,
                    score,
                });
            }
        }
    }
    if failed > 0 {
        return Err(GradCheckError::Mismatch {
            worst: worst.expect("a failed element was recorded"),
            failed,
            checked,
        });
    }
    Ok(GradCheckReport { checked, worst })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_include_ends() {
        assert_eq!(sample_elements(10, Some(3)), vec![0, 4, 9]);
        assert_eq!(sample_elements(3, Some(5)), vec![0, 1, 2]);
        assert_eq!(unravel(5, &[2, 3]), vec![1, 2]);
    }

    #[test]
    fn passes_a_correct_rule() {
        let x = Tensor::from_vec(vec![0.3, -1.2, 2.0], &[3]);
        let report = check_gradients(|v| v[0].exp().mul(&v[0]), &[x], &Default::default()).unwrap();
        assert_eq!(report.checked, 3);
    }
}
