//! AdamW (Loshchilov & Hutter) with decoupled weight decay, as `torch.optim.AdamW`.

use autograd::Tensor;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::params::ParamStore;

/// AdamW hyper-parameters (PyTorch's defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamWConfig {
    /// First-moment decay β₁.
    pub beta1: f64,
    /// Second-moment decay β₂.
    pub beta2: f64,
    /// Denominator guard ε.
    pub eps: f64,
    /// Decoupled weight decay λ (applied only to parameters marked `decay`).
    pub weight_decay: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.01,
        }
    }
}

/// The optimiser and its whole state; serialise it to resume a run exactly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamW {
    /// Hyper-parameters.
    pub config: AdamWConfig,
    /// Steps taken.
    pub step: u64,
    names: Vec<String>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
}

impl AdamW {
    /// Zero moments for every parameter of `store`.
    pub fn new(config: AdamWConfig, store: &ParamStore<f32>) -> Self {
        Self {
            config,
            step: 0,
            names: store.iter().map(|p| p.name.clone()).collect(),
            m: store.iter().map(|p| vec![0.0; p.value.numel()]).collect(),
            v: store.iter().map(|p| vec![0.0; p.value.numel()]).collect(),
        }
    }

    /// Checks that a (deserialised) state belongs to `store`: same names, same sizes.
    ///
    /// # Errors
    /// A message naming the first parameter that differs.
    pub fn check_matches(&self, store: &ParamStore<f32>) -> Result<(), String> {
        if self.names.len() != store.len() {
            return Err(format!(
                "optimiser state has {} parameters, the model {}",
                self.names.len(),
                store.len()
            ));
        }
        for ((name, m), p) in self.names.iter().zip(&self.m).zip(store.iter()) {
            if *name != p.name || m.len() != p.value.numel() {
                return Err(format!(
                    "optimiser state holds `{name}` ({} values) where the model has `{}` ({} values)",
                    m.len(),
                    p.name,
                    p.value.numel()
                ));
            }
        }
        Ok(())
    }

    /// The moments `(name, m, v)` of every parameter, in store order (for checkpoints).
    pub fn moments(&self) -> impl Iterator<Item = (&str, &[f32], &[f32])> {
        self.names
            .iter()
            .zip(&self.m)
            .zip(&self.v)
            .map(|((n, m), v)| (n.as_str(), m.as_slice(), v.as_slice()))
    }

    /// Rebuilds a state from saved moments (`(name, m, v)` in store order) and a step
    /// count.
    ///
    /// # Errors
    /// A message naming the first parameter whose moments are missing or mis-sized.
    pub fn from_moments(
        config: AdamWConfig,
        step: u64,
        store: &ParamStore<f32>,
        mut moments: impl FnMut(&str) -> Option<(Vec<f32>, Vec<f32>)>,
    ) -> Result<Self, String> {
        let mut state = Self::new(config, store);
        state.step = step;
        for ((p, m), v) in store.iter().zip(&mut state.m).zip(&mut state.v) {
            let (saved_m, saved_v) =
                moments(&p.name).ok_or_else(|| format!("no optimiser moments for `{}`", p.name))?;
            if saved_m.len() != m.len() || saved_v.len() != v.len() {
                return Err(format!(
                    "optimiser moments for `{}` hold {} values, the parameter {}",
                    p.name,
                    saved_m.len(),
                    m.len()
                ));
            }
            *m = saved_m;
            *v = saved_v;
        }
        Ok(state)
    }

    /// One update with learning rate `lr`:
    /// `w ← w − lr·λ·w` (decayed parameters only), then `w ← w − lr·m̂/(√v̂ + ε)`.
    ///
    /// # Panics
    /// If `grads` does not match the store parameter for parameter.
    #[track_caller]
    pub fn update(&mut self, store: &mut ParamStore<f32>, grads: &[Tensor<f32>], lr: f64) {
        let all = vec![true; store.len()];
        self.update_masked(store, grads, lr, &all);
    }

    /// [`update`](Self::update) for the parameters whose `trainable` entry is true only: the
    /// others keep their values and moments (no step, no weight decay) — a frozen part of the
    /// network. The step count advances once for all.
    ///
    /// # Panics
    /// If `grads` or `trainable` does not match the store parameter for parameter.
    #[track_caller]
    pub fn update_masked(
        &mut self,
        store: &mut ParamStore<f32>,
        grads: &[Tensor<f32>],
        lr: f64,
        trainable: &[bool],
    ) {
        assert_eq!(
            grads.len(),
            store.len(),
            "AdamW: {} gradients for {} parameters",
            grads.len(),
            store.len()
        );
        assert_eq!(
            trainable.len(),
            store.len(),
            "AdamW: {} trainable flags for {} parameters",
            trainable.len(),
            store.len()
        );
        self.step += 1;
        let AdamWConfig {
            beta1,
            beta2,
            eps,
            weight_decay,
        } = self.config;
        let t = self.step as i32;
        let bc1 = 1.0 - beta1.powi(t);
        let bc2 = 1.0 - beta2.powi(t);
        let step_size = (lr / bc1) as f32;
        let inv_sqrt_bc2 = (1.0 / bc2.sqrt()) as f32;
        let (b1, b2, eps) = (beta1 as f32, beta2 as f32, eps as f32);
        // Each parameter's update is independent of the others' and element-wise within it,
        // so the parameters are updated in parallel with the same bits as one after another.
        let work: Vec<_> = store
            .iter_mut()
            .zip(grads)
            .zip(&mut self.m)
            .zip(&mut self.v)
            .zip(trainable)
            .filter(|(_, on)| **on)
            .map(|(t, _)| t)
            .collect();
        work.into_par_iter().for_each(|(((param, g), m), v)| {
            assert_eq!(
                param.value.shape(),
                g.shape(),
                "AdamW: gradient {:?} for `{}` of shape {:?}",
                g.shape(),
                param.name,
                param.value.shape()
            );
            let decay = if param.decay {
                (1.0 - lr * weight_decay) as f32
            } else {
                1.0
            };
            let w = param.value.data_mut();
            for (((w, &g), m), v) in w
                .iter_mut()
                .zip(g.data())
                .zip(m.iter_mut())
                .zip(v.iter_mut())
            {
                *m = b1 * *m + (1.0 - b1) * g;
                *v = b2 * *v + (1.0 - b2) * g * g;
                *w = *w * decay - step_size * *m / (v.sqrt() * inv_sqrt_bc2 + eps);
            }
        });
    }
}
