//! An exponential moving average of the weights (Polyak averaging, "EMA").

use crate::ParamStore;

/// The running average `θ̄ ← β_n·θ̄ + (1 − β_n)·θ` of a store's parameters, updated after
/// every optimiser step. `β_n = min(β, (1 + n)/(10 + n))` after `n` earlier updates (the
/// warm-up of TensorFlow's `ExponentialMovingAverage`), so the first steps, whose weights
/// are far from the trained ones, are soon forgotten.
#[derive(Clone, Debug)]
pub struct WeightAverage {
    /// The asymptotic decay `β` (in `[0, 1)`).
    pub decay: f64,
    /// The averaged weights, with the names and shapes of the live store.
    pub store: ParamStore<f32>,
    /// Updates so far (`n`).
    pub updates: u64,
}

impl WeightAverage {
    /// An average that starts at the live weights, with no update yet (a resumed run loads
    /// its values into `store` and sets `updates`).
    ///
    /// # Panics
    /// If `decay` is not in `[0, 1)`.
    #[track_caller]
    pub fn new(decay: f64, live: &ParamStore<f32>) -> Self {
        assert!(
            (0.0..1.0).contains(&decay),
            "WeightAverage::new: decay {decay} is not in [0, 1)"
        );
        Self {
            decay,
            store: live.clone(),
            updates: 0,
        }
    }

    /// The decay the next update applies.
    pub fn next_decay(&self) -> f64 {
        let n = self.updates as f64;
        self.decay.min((1.0 + n) / (10.0 + n))
    }

    /// Moves the average toward the live weights.
    ///
    /// # Panics
    /// If `live` does not have the average's parameters (another model).
    #[track_caller]
    pub fn update(&mut self, live: &ParamStore<f32>) {
        assert_eq!(
            live.len(),
            self.store.len(),
            "WeightAverage::update: {} live parameters for {} averaged",
            live.len(),
            self.store.len()
        );
        let beta = self.next_decay() as f32;
        for (avg, p) in self.store.iter_mut().zip(live.iter()) {
            assert_eq!(
                avg.value.shape(),
                p.value.shape(),
                "WeightAverage::update: `{}` has shape {:?} live and {:?} averaged",
                p.name,
                p.value.shape(),
                avg.value.shape()
            );
            avg.value
                .data_mut()
                .iter_mut()
                .zip(p.value.data())
                .for_each(|(a, &x)| *a = beta * *a + (1.0 - beta) * x);
        }
        self.updates += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use autograd::Tensor;

    fn store(v: f32) -> ParamStore<f32> {
        let mut s = ParamStore::new();
        s.add("w", Tensor::from_vec(vec![v, 2.0 * v], &[2]), true);
        s
    }

    #[test]
    fn the_average_follows_the_warmed_up_decay() {
        let mut avg = WeightAverage::new(0.5, &store(0.0));
        // n = 0: β = min(0.5, 1/10) = 0.1.
        avg.update(&store(1.0));
        assert!((avg.store.iter().next().unwrap().value.data()[0] - 0.9).abs() < 1e-6);
        // n = 1: β = min(0.5, 2/11) = 2/11.
        avg.update(&store(1.0));
        let expected = 2.0 / 11.0 * 0.9 + 9.0 / 11.0;
        let got = avg.store.iter().next().unwrap().value.data();
        assert!((got[0] - expected).abs() < 1e-6);
        assert!((got[1] - 2.0 * expected).abs() < 1e-6);
        assert_eq!(avg.updates, 2);
        // Far on, β is the asymptotic decay.
        avg.updates = 1000;
        assert_eq!(avg.next_decay(), 0.5);
    }

    #[test]
    fn a_constant_weight_stays_put() {
        let mut avg = WeightAverage::new(0.999, &store(3.0));
        for _ in 0..50 {
            avg.update(&store(3.0));
        }
        assert_eq!(avg.store.iter().next().unwrap().value.data(), &[3.0, 6.0]);
    }

    #[test]
    #[should_panic(expected = "not in [0, 1)")]
    fn a_decay_of_one_is_refused() {
        WeightAverage::new(1.0, &store(0.0));
    }
}
