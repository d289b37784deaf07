//! Linear warm-up followed by cosine decay.

use serde::{Deserialize, Serialize};

/// `lr(s)` for step `s = 1, 2, …`: `base·s/warmup` during warm-up, then a cosine from `base`
/// down to `base·final_fraction` at `total` steps, constant after.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LrSchedule {
    /// Peak learning rate.
    pub base: f64,
    /// Warm-up steps.
    pub warmup: u64,
    /// Step at which the decay ends.
    pub total: u64,
    /// Final rate as a fraction of `base`.
    pub final_fraction: f64,
}

impl LrSchedule {
    /// The learning rate of step `step` (1-based).
    pub fn at(&self, step: u64) -> f64 {
        let step = step.max(1);
        if step <= self.warmup {
            return self.base * step as f64 / self.warmup as f64;
        }
        let span = self.total.saturating_sub(self.warmup).max(1);
        let progress = ((step - self.warmup) as f64 / span as f64).min(1.0);
        let floor = self.base * self.final_fraction;
        floor + (self.base - floor) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warms_up_then_decays_to_the_floor() {
        let s = LrSchedule {
            base: 1e-3,
            warmup: 10,
            total: 110,
            final_fraction: 0.1,
        };
        assert!((s.at(5) - 5e-4).abs() < 1e-15);
        assert!((s.at(10) - 1e-3).abs() < 1e-15);
        assert!((s.at(60) - (1e-4 + 9e-4 * 0.5)).abs() < 1e-12);
        assert!((s.at(110) - 1e-4).abs() < 1e-15);
        assert!((s.at(500) - 1e-4).abs() < 1e-15);
        assert!(s.at(30) > s.at(31));
    }
}
