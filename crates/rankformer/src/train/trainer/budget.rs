//! A wall-clock budget: calibrate the speed, plan the step count, re-plan after the first
//! epoch, so the schedules end within `--max-minutes`.

use std::time::Instant;

use trajdata::window::Window;

use super::Trainer;
use crate::predict::evaluate;

/// Steps timed to plan a time-budgeted run.
pub(super) const CALIBRATION_STEPS: u64 = 40;
/// Untimed steps before calibration (allocator and caches warm up).
pub(super) const CALIBRATION_WARMUP: u64 = 10;
/// Fraction of a time budget kept free for the last validation and checkpoint.
pub(super) const BUDGET_MARGIN: f64 = 0.03;
/// Validation windows timed to estimate a validation pass.
const VAL_SAMPLE: usize = 64;

impl Trainer<'_> {
    /// The budget in seconds, when the run has one.
    pub(super) fn budget_seconds(&self) -> Option<f64> {
        self.config.train.max_minutes.map(|m| m * 60.0)
    }

    /// Fixes the step count from the measured speed so training and its validations fit the
    /// budget.
    pub(super) fn plan(&mut self, seconds_per_step: f64) {
        let budget = self.budget_seconds().expect("planning needs a budget");
        let val_seconds = self.agree(self.time_validation_sample());
        let per_step = seconds_per_step + val_seconds / self.steps_per_epoch as f64;
        let left = (budget * (1.0 - BUDGET_MARGIN) - self.clock() - val_seconds).max(0.0);
        let more = (left / per_step).floor() as u64;
        let cap = self.config.train.epochs * self.steps_per_epoch;
        self.state.total_steps = (self.state.step + more).clamp(self.state.step.max(1), cap);
    }

    /// Re-plans from the measured cost of a whole epoch per step (validation included).
    pub(super) fn replan(&mut self, seconds_per_step: f64) {
        let budget = self.budget_seconds().expect("planning needs a budget");
        let left = (budget * (1.0 - BUDGET_MARGIN) - self.clock()).max(0.0);
        let more = (left / seconds_per_step.max(1e-9)).floor() as u64;
        let cap = self.config.train.epochs * self.steps_per_epoch;
        self.state.total_steps = (self.state.step + more).clamp(self.state.step.max(1), cap);
    }

    /// Seconds of one validation pass, extrapolated from evenly spaced sample windows.
    pub(super) fn time_validation_sample(&self) -> f64 {
        let val = &self.data.val;
        let stride = (val.len() / VAL_SAMPLE).max(1);
        let sample: Vec<Window> = val
            .iter()
            .step_by(stride)
            .take(VAL_SAMPLE)
            .cloned()
            .collect();
        let t0 = Instant::now();
        evaluate(
            &self.model,
            &self.store,
            &sample,
            &self.data.scene,
            self.config.train.eval_batch_scenes,
        );
        t0.elapsed().as_secs_f64() * val.len() as f64 / sample.len() as f64
    }
}
