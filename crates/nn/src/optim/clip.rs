//! Gradient clipping by global norm.

use autograd::Tensor;

/// Scales all gradients by `max_norm / ‖g‖` when their global L2 norm `‖g‖` exceeds
/// `max_norm` (as `torch.nn.utils.clip_grad_norm_`, with its `1e-6` guard). Returns the norm
/// before clipping, accumulated in f64.
pub fn clip_grad_norm(grads: &mut [Tensor<f32>], max_norm: f64) -> f64 {
    let total: f64 = grads
        .iter()
        .flat_map(|g| g.data().iter())
        .map(|&x| (x as f64) * (x as f64))
        .sum::<f64>()
        .sqrt();
    let scale = max_norm / (total + 1e-6);
    if scale < 1.0 {
        let s = scale as f32;
        for g in grads.iter_mut() {
            g.data_mut().iter_mut().for_each(|x| *x *= s);
        }
    }
    total
}
