//! Anchored proposals (MultiPath's and EigenTrajectory's idea): `K` prototypes of future
//! motion in the agent frame, found by k-means over the training futures, that the decoder's
//! modes are residuals to. The modes start spread over what people do (not collapsed onto
//! the mean path), and with [`Anchors::KmeansAssigned`] the ranker's target is a
//! classification over fixed prototypes that the scene can inform.

use autograd::Tensor;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use trajdata::batch::batch;
use trajdata::scene::{SceneConfig, Transform, scene_transformed};
use trajdata::window::Window;

use crate::config::{ModelConfig, TrajectoryBase};
use crate::input::{Decode, ModelInput};
use crate::model::{constant_velocity_base, residual_units};

/// The name of the anchors in a parameter store and a checkpoint (`[K, 2·T_pred]`, frozen:
/// the network reads them as constants, so no gradient or weight decay moves them).
pub const ANCHORS_PARAM: &str = "decoder.anchors";

/// Whether the modes are residuals to fixed prototypes of future motion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Anchors {
    /// Every mode is decoded from the trajectory base alone (the paper's).
    #[default]
    None,
    /// Mode `k` is the trajectory base plus anchor `a_k` plus its decoded residual; the
    /// anchors are the k-means centres of the training targets' futures relative to the
    /// base, in the agent frame (and its units), computed once when a run starts.
    Kmeans,
    /// [`Kmeans`](Self::Kmeans), and each target's winner-takes-all terms train the mode
    /// whose anchor is nearest its future, not the nearest prediction (MultiPath's
    /// assignment): fixed by the data, so no mode starves and the ranker learns a
    /// classification over anchors.
    KmeansAssigned,
}

impl Anchors {
    /// Whether the modes have anchors.
    pub fn on(self) -> bool {
        !matches!(self, Self::None)
    }
}

/// Iterations of Lloyd's algorithm after the k-means++ seeding.
const LLOYD_ITERATIONS: usize = 50;

/// The training targets' futures relative to the trajectory base, in the agent frame and
/// its units (divided by the frame scale; under `model.speed_anchors` also by each agent's
/// residual unit `σ_i`): one row of `2·T_pred` values per target, and with
/// `mirror` each row's reflection (`y ↦ −y`) too, the symmetry the augmentation trains.
pub fn base_residuals(
    windows: &[Window],
    scene: &SceneConfig,
    model: &ModelConfig,
    mirror: bool,
) -> Vec<f64> {
    let pred = model.pred;
    let mut rows = Vec::new();
    for w in windows {
        let s = scene_transformed(w, scene, &Transform::IDENTITY);
        let x = ModelInput::<f64>::for_model(&batch(&[&s], None), Decode::Targets, model);
        let base = match model.trajectory_base {
            TrajectoryBase::ConstantVelocity => {
                constant_velocity_base(&x.base_velocity, pred, model.dt)
            }
            TrajectoryBase::LastPosition => Tensor::zeros(&[x.real_agents(), 1, pred, 2]),
        };
        let units = model.speed_anchors.then(|| residual_units(model, &x));
        let (future, base) = (x.future.data(), base.data());
        for mi in (0..x.real_agents()).filter(|&mi| x.target[mi]) {
            let scale = x.frame_scale[x.real[mi]];
            let unit = units.as_ref().map_or(1.0, |u| u.data()[mi]);
            let at = mi * pred * 2;
            let row: Vec<f64> = (0..pred * 2)
                .map(|j| (future[at + j] / scale - base[at + j]) / unit)
                .collect();
            if mirror {
                rows.extend(
                    row.iter()
                        .enumerate()
                        .map(|(j, v)| if j % 2 == 1 { -v } else { *v }),
                );
            }
            rows.extend(row);
        }
    }
    rows
}

/// Squared Euclidean distance of two rows.
fn distance2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// The index and squared distance of the centre nearest `row`.
fn nearest(row: &[f64], centres: &[f64], dim: usize) -> (usize, f64) {
    centres
        .chunks(dim)
        .map(|c| distance2(row, c))
        .enumerate()
        .fold(
            (0, f64::INFINITY),
            |best, (i, d)| if d < best.1 { (i, d) } else { best },
        )
}

/// `k` centres of the rows of `points` (`dim` values each) by k-means++ seeding (drawn from
/// `seed`) and Lloyd's iterations; a centre left without points is moved to the point
/// farthest from its centre. Deterministic for a seed.
///
/// # Errors
/// If there are fewer rows than `k`, or a value is not finite.
pub fn kmeans(points: &[f64], dim: usize, k: usize, seed: u64) -> Result<Vec<f64>, String> {
    assert!(dim > 0 && k > 0, "kmeans: dim {dim}, k {k}");
    assert!(
        points.len().is_multiple_of(dim),
        "kmeans: {} values are not rows of {dim}",
        points.len()
    );
    let n = points.len() / dim;
    if n < k {
        return Err(format!(
            "{k} anchors need at least {k} target futures in the training part, it has {n}"
        ));
    }
    if points.iter().any(|v| !v.is_finite()) {
        return Err("a training future is not finite".into());
    }
    let row = |i: usize| &points[i * dim..(i + 1) * dim];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut centres = row(rng.random_range(0..n)).to_vec();
    let mut d2: Vec<f64> = (0..n).map(|i| distance2(row(i), &centres)).collect();
    while centres.len() < k * dim {
        let total: f64 = d2.iter().sum();
        let pick = if total > 0.0 {
            let mut u = rng.random::<f64>() * total;
            d2.iter()
                .position(|&d| {
                    u -= d;
                    u <= 0.0
                })
                .unwrap_or(n - 1)
        } else {
            rng.random_range(0..n)
        };
        let c = row(pick).to_vec();
        for (i, d) in d2.iter_mut().enumerate() {
            *d = d.min(distance2(row(i), &c));
        }
        centres.extend(c);
    }
    let mut assign = vec![0usize; n];
    for _ in 0..LLOYD_ITERATIONS {
        let mut changed = false;
        let mut far = (0usize, -1.0f64);
        for (i, a) in assign.iter_mut().enumerate() {
            let (c, d) = nearest(row(i), &centres, dim);
            changed |= *a != c;
            *a = c;
            if d > far.1 {
                far = (i, d);
            }
        }
        let mut sums = vec![0.0; k * dim];
        let mut counts = vec![0usize; k];
        for (i, &a) in assign.iter().enumerate() {
            counts[a] += 1;
            for (s, v) in sums[a * dim..(a + 1) * dim].iter_mut().zip(row(i)) {
                *s += v;
            }
        }
        for c in 0..k {
            let centre = &mut centres[c * dim..(c + 1) * dim];
            if counts[c] == 0 {
                centre.copy_from_slice(row(far.0));
                changed = true;
            } else {
                for (x, s) in centre.iter_mut().zip(&sums[c * dim..(c + 1) * dim]) {
                    *x = s / counts[c] as f64;
                }
            }
        }
        if !changed {
            break;
        }
    }
    Ok(centres)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kmeans_finds_separated_clusters() {
        // Three tight clusters around (0,0), (10,0), (0,10).
        let mut pts = Vec::new();
        for (cx, cy) in [(0.0, 0.0), (10.0, 0.0), (0.0, 10.0)] {
            for j in 0..20 {
                let o = (j as f64 - 9.5) * 0.01;
                pts.extend([cx + o, cy - o]);
            }
        }
        let c = kmeans(&pts, 2, 3, 7).unwrap();
        let mut found: Vec<(i64, i64)> = c
            .chunks(2)
            .map(|p| (p[0].round() as i64, p[1].round() as i64))
            .collect();
        found.sort();
        assert_eq!(found, vec![(0, 0), (0, 10), (10, 0)]);
        assert_eq!(
            c,
            kmeans(&pts, 2, 3, 7).unwrap(),
            "deterministic for a seed"
        );
    }

    #[test]
    fn kmeans_refuses_too_few_points_and_non_finite_values() {
        assert!(
            kmeans(&[0.0, 1.0], 2, 2, 0)
                .unwrap_err()
                .contains("at least 2")
        );
        assert!(kmeans(&[0.0, f64::NAN, 1.0, 1.0], 2, 1, 0).is_err());
    }

    #[test]
    fn kmeans_with_repeated_points_keeps_every_centre_finite() {
        let pts = vec![1.0; 2 * 10];
        let c = kmeans(&pts, 2, 4, 3).unwrap();
        assert_eq!(c.len(), 8);
        assert!(c.iter().all(|v| (*v - 1.0).abs() < 1e-12));
    }
}
