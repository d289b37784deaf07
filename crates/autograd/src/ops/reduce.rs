//! Reductions over axes and arg-extrema.

use crate::element::Float;
use crate::kernels::elementwise::map;
use crate::kernels::reduce::{
    Extremum, arg_extremum, extremum_axes, keepdim_shape, normalize_axes, reduced_shape, sum_axes,
};
use crate::op::Op;
use crate::shape::{normalize_axis, numel};
use crate::tensor::Tensor;
use crate::var::Var;

impl<T: Float> Var<T> {
    /// Sum over `axes` (negative axes count from the end), keeping them as size-1 dimensions
    /// when `keepdim` is set.
    ///
    /// # Panics
    /// If an axis is out of range.
    #[track_caller]
    pub fn sum(&self, axes: &[isize], keepdim: bool) -> Var<T> {
        let axes = normalize_axes("sum", axes, self.rank());
        let summed = sum_axes(self.value(), &axes);
        let value = summed.reshape(&reduced_shape(self.shape(), &axes, keepdim));
        self.tape().record(&[self], value, || Op::Sum {
            in_shape: self.shape().to_vec(),
            keep_shape: summed.shape().to_vec(),
        })
    }

    /// Sum of every element (a scalar).
    pub fn sum_all(&self) -> Var<T> {
        let axes: Vec<isize> = (0..self.rank() as isize).collect();
        self.sum(&axes, false)
    }

    /// Mean over `axes`.
    ///
    /// # Panics
    /// If an axis is out of range.
    #[track_caller]
    pub fn mean(&self, axes: &[isize], keepdim: bool) -> Var<T> {
        let axes = normalize_axes("mean", axes, self.rank());
        let count: usize = axes.iter().map(|&a| self.shape()[a]).product();
        let scale = T::ONE / T::from_usize(count.max(1));
        let summed = sum_axes(self.value(), &axes);
        let value =
            map(&summed, |v| v * scale).reshape(&reduced_shape(self.shape(), &axes, keepdim));
        self.tape().record(&[self], value, || Op::Mean {
            in_shape: self.shape().to_vec(),
            keep_shape: summed.shape().to_vec(),
            count: count.max(1),
        })
    }

    /// Mean of every element (a scalar).
    pub fn mean_all(&self) -> Var<T> {
        let axes: Vec<isize> = (0..self.rank() as isize).collect();
        self.mean(&axes, false)
    }

    /// Maximum over `axes`; the gradient goes to the first maximal element.
    ///
    /// # Panics
    /// If an axis is out of range or a reduced axis is empty.
    #[track_caller]
    pub fn max(&self, axes: &[isize], keepdim: bool) -> Var<T> {
        self.extremum("max", axes, keepdim, Extremum::Max)
    }

    /// Minimum over `axes`; the gradient goes to the first minimal element.
    ///
    /// # Panics
    /// If an axis is out of range or a reduced axis is empty.
    #[track_caller]
    pub fn min(&self, axes: &[isize], keepdim: bool) -> Var<T> {
        self.extremum("min", axes, keepdim, Extremum::Min)
    }

    #[track_caller]
    fn extremum(&self, name: &str, axes: &[isize], keepdim: bool, which: Extremum) -> Var<T> {
        let axes = normalize_axes(name, axes, self.rank());
        assert!(
            axes.iter().all(|&a| self.shape()[a] > 0),
            "{name}: cannot reduce an empty axis of shape {:?}",
            self.shape()
        );
        let (best, arg) = extremum_axes(self.value(), &axes, which);
        let value = best.reshape(&reduced_shape(self.shape(), &axes, keepdim));
        debug_assert_eq!(numel(&keepdim_shape(self.shape(), &axes)), arg.len());
        self.tape().record(&[self], value, || Op::Extremum {
            in_shape: self.shape().to_vec(),
            arg,
        })
    }

    /// Index of the largest element along `axis` (first on ties); no gradient.
    ///
    /// # Panics
    /// If the axis is out of range or empty.
    #[track_caller]
    pub fn argmax(&self, axis: isize) -> Tensor<usize> {
        self.arg_extremum("argmax", axis, Extremum::Max)
    }

    /// Index of the smallest element along `axis` (first on ties); no gradient.
    ///
    /// # Panics
    /// If the axis is out of range or empty.
    #[track_caller]
    pub fn argmin(&self, axis: isize) -> Tensor<usize> {
        self.arg_extremum("argmin", axis, Extremum::Min)
    }

    #[track_caller]
    fn arg_extremum(&self, name: &str, axis: isize, which: Extremum) -> Tensor<usize> {
        let axis = normalize_axis(name, axis, self.rank());
        assert!(
            self.shape()[axis] > 0,
            "{name}: axis {axis} of shape {:?} is empty",
            self.shape()
        );
        arg_extremum(self.value(), axis, which)
    }
}
