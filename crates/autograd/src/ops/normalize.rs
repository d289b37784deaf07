//! Softmax family, layer norm and the losses built on them.

use crate::element::Float;
use crate::kernels::elementwise::zip_same;
use crate::kernels::layer_norm::{layer_norm, layer_norm_inference};
use crate::kernels::softmax::{log_softmax, softmax};
use crate::op::Op;
use crate::shape::normalize_axis;
use crate::tensor::Tensor;
use crate::var::Var;

impl<T: Float> Var<T> {
    /// Softmax along `axis`, numerically stable. Entries equal to `-inf` are masked (weight
    /// 0); a row that is masked everywhere gives zeros and passes no gradient.
    ///
    /// # Panics
    /// If the axis is out of range.
    #[track_caller]
    pub fn softmax(&self, axis: isize) -> Var<T> {
        let axis = normalize_axis("softmax", axis, self.rank());
        let out = softmax(self.value(), axis);
        self.tape()
            .record(&[self], out.clone(), || Op::Softmax { axis, out })
    }

    /// Log-softmax along `axis`, numerically stable. Masked (`-inf`) entries give `-inf` and
    /// no gradient; a row that is masked everywhere gives zeros and passes no gradient.
    ///
    /// # Panics
    /// If the axis is out of range.
    #[track_caller]
    pub fn log_softmax(&self, axis: isize) -> Var<T> {
        let axis = normalize_axis("log_softmax", axis, self.rank());
        let out = log_softmax(self.value(), axis);
        self.tape().record(&[self], out.clone(), || Op::LogSoftmax {
            axis,
            x: self.value().clone(),
            out,
        })
    }

    /// Fused layer normalisation over the last axis: `γ ⊙ (x − μ)/sqrt(σ² + eps) + β`, with
    /// the biased variance (as PyTorch's `LayerNorm`).
    ///
    /// # Panics
    /// If `gamma` and `beta` are not vectors of the last dimension's length.
    #[track_caller]
    pub fn layer_norm(&self, gamma: &Var<T>, beta: &Var<T>, eps: T) -> Var<T> {
        if !self.tape().is_recording() {
            let value = layer_norm_inference(self.value(), gamma.value(), beta.value(), eps);
            return self.tape().constant(value);
        }
        let (value, saved) = layer_norm(self.value(), gamma.value(), beta.value(), eps);
        self.tape()
            .record(&[self, gamma, beta], value, || Op::LayerNorm {
                saved,
                gamma: gamma.value().clone(),
            })
    }

    /// Mean squared error `mean((self − target)²)` over all elements (a scalar). The target
    /// receives a gradient too when it needs one.
    ///
    /// # Panics
    /// If the shapes differ.
    #[track_caller]
    pub fn mse(&self, target: &Var<T>) -> Var<T> {
        let diff = zip_same("mse", self.value(), target.value(), |a, b| a - b);
        let n = T::from_usize(diff.numel().max(1));
        let loss: T = diff.data().iter().map(|&d| d * d).sum::<T>() / n;
        self.tape()
            .record(&[self, target], Tensor::scalar(loss), || Op::Mse { diff })
    }

    /// Cross-entropy with soft targets: the mean over rows of `−Σ_j q_j · log softmax(z)_j`
    /// along `axis`, where `self` holds the logits `z` and `target` the probabilities `q`
    /// (rows need not sum to one; entries with `q = 0` contribute nothing, even at masked
    /// `-inf` logits). The target gets no gradient.
    ///
    /// # Panics
    /// If the shapes differ or the axis is out of range.
    #[track_caller]
    pub fn soft_cross_entropy(&self, target: &Tensor<T>, axis: isize) -> Var<T> {
        let axis = normalize_axis("soft_cross_entropy", axis, self.rank());
        assert_eq!(
            self.shape(),
            target.shape(),
            "soft_cross_entropy: logits {:?} and targets {:?} differ",
            self.shape(),
            target.shape()
        );
        let logp = log_softmax(self.value(), axis);
        let rows = (self.value().numel() / self.shape()[axis].max(1)).max(1);
        let total: T = logp
            .data()
            .iter()
            .zip(target.data())
            .filter(|&(_, &q)| q != T::ZERO)
            .map(|(&lp, &q)| -q * lp)
            .sum();
        let value = Tensor::scalar(total / T::from_usize(rows));
        self.tape().record(&[self], value, || Op::SoftCrossEntropy {
            probs: softmax(self.value(), axis),
            target: target.clone(),
            axis,
            rows,
        })
    }
}
