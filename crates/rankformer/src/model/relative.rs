//! `Δs_ij`: the relative motion states of every pair of agents present in one scene and
//! frame, what the spatial bias MLPs `b_ij = MLP(Δs_ij)` run on.

use autograd::{Float, Tensor, Var};
use nn::Binding;
use trajdata::scene::STATE_DIM;

use crate::input::ModelInput;

/// `Δs_ij = s_i − s_j` (world-frame states; in heading frames turned into `i`'s frame) for every pair of agents present in the same
/// scene and frame: the rows the bias MLPs run on, and where each grid cell finds its pair.
pub(super) struct RelativeStates<T: Float> {
    /// `[P, 7]`.
    pub(super) ds: Var<T>,
    /// Per cell of `[S·T, N, N]`: its pair's row (pairs with an absent agent name row 0;
    /// they are masked keys or dropped queries, so their bias is never used).
    pub(super) cell_pairs: Vec<usize>,
}

/// The relative states of `input` (turned into each query agent's frame when
/// `heading_frames`; in speed-scaled frames in units of its speed).
pub(super) fn relative_states<T: Float>(
    p: &Binding<T>,
    input: &ModelInput<T>,
    heading_frames: bool,
) -> RelativeStates<T> {
    // In speed-scaled frames each query agent's row is in units of its own speed.
    let (s, n, t) = (input.scenes, input.agents, input.obs);
    let wd = input.world.data();
    let present = |si: usize, a: usize, ti: usize| input.obs_mask[(si * n + a) * t + ti];
    let state =
        |si: usize, a: usize, ti: usize| &wd[((si * n + a) * t + ti) * STATE_DIM..][..STATE_DIM];
    let pairs: usize = (0..s * t)
        .map(|c| (0..n).filter(|&a| present(c / t, a, c % t)).count().pow(2))
        .sum();
    let mut values = Vec::with_capacity(pairs.max(1) * STATE_DIM);
    let mut cell_pairs = vec![0; s * t * n * n];
    for si in 0..s {
        for ti in 0..t {
            for i in (0..n).filter(|&i| present(si, i, ti)) {
                let si_state = state(si, i, ti);
                // In heading frames, Δs_ij is turned into i's frame (and the heading
                // difference wrapped), so that the bias, like every other input, does not
                // change when the whole scene is rotated.
                let angle = input.frame_angle[si * n + i];
                let (sin, cos) = (-angle).sin_cos();
                let unit = input.frame_scale[si * n + i];
                for j in (0..n).filter(|&j| present(si, j, ti)) {
                    cell_pairs[((si * t + ti) * n + i) * n + j] = values.len() / STATE_DIM;
                    let mut ds = [T::ZERO; STATE_DIM];
                    for (c, (&a, &b)) in si_state.iter().zip(state(si, j, ti)).enumerate() {
                        ds[c] = a - b;
                    }
                    if heading_frames {
                        for c in [0, 2, 4] {
                            let (x, y) = (ds[c].to_f64(), ds[c + 1].to_f64());
                            ds[c] = T::from_f64(cos * x - sin * y);
                            ds[c + 1] = T::from_f64(sin * x + cos * y);
                        }
                        // Wrapped into (−π, π] by `atan2(sin h, cos h)`. Within that
                        // range the wrap is `h` itself to a few ulps of f64, which rounding
                        // back to f32 removes (`h` is a difference of f32 values): the
                        // three calls are made only where they change something.
                        let h = ds[6].to_f64();
                        if h.abs() > std::f64::consts::PI {
                            ds[6] = T::from_f64(h.sin().atan2(h.cos()));
                        }
                    }
                    if unit != 1.0 {
                        for v in &mut ds[..6] {
                            *v = T::from_f64(v.to_f64() / unit);
                        }
                    }
                    values.extend_from_slice(&ds);
                }
            }
        }
    }
    if values.is_empty() {
        values = vec![T::ZERO; STATE_DIM];
    }
    let rows = values.len() / STATE_DIM;
    RelativeStates {
        ds: p.constant(Tensor::from_vec(values, &[rows, STATE_DIM])),
        cell_pairs,
    }
}
