//! `Tensor<T>`: an immutable, contiguous, row-major n-dimensional array with shared storage.

use std::fmt;
use std::sync::Arc;

use faer::{MatMut, MatRef};
use rand::{Rng, RngExt};

use crate::element::Float;
use crate::shape::{numel, strides};

/// A contiguous row-major array of any rank (rank 0 is a scalar).
///
/// Storage is reference-counted: cloning a tensor, reshaping it or recording it on a tape
/// never copies the elements. Mutation goes through [`Tensor::data_mut`], which copies only
/// when the storage is shared (copy-on-write).
#[derive(Clone, PartialEq)]
pub struct Tensor<T> {
    data: Arc<Vec<T>>,
    shape: Vec<usize>,
}

impl<T: Copy> Tensor<T> {
    /// Wraps a vector as a tensor of the given shape.
    ///
    /// # Panics
    /// If the vector's length is not the product of the shape.
    #[track_caller]
    pub fn from_vec(data: Vec<T>, shape: &[usize]) -> Self {
        assert_eq!(
            data.len(),
            numel(shape),
            "Tensor::from_vec: {} elements cannot have shape {:?}",
            data.len(),
            shape
        );
        Self {
            data: Arc::new(data),
            shape: shape.to_vec(),
        }
    }

    /// A tensor with every element equal to `value`.
    pub fn full(shape: &[usize], value: T) -> Self {
        Self::from_vec(vec![value; numel(shape)], shape)
    }

    /// A tensor whose element at each flat (row-major) index is `f(index)`.
    pub fn from_fn(shape: &[usize], f: impl FnMut(usize) -> T) -> Self {
        Self::from_vec((0..numel(shape)).map(f).collect(), shape)
    }

    /// The shape.
    #[inline]
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// The number of dimensions.
    #[inline]
    pub fn rank(&self) -> usize {
        self.shape.len()
    }

    /// The number of elements.
    #[inline]
    pub fn numel(&self) -> usize {
        self.data.len()
    }

    /// The elements in row-major order.
    #[inline]
    pub fn data(&self) -> &[T] {
        &self.data
    }

    /// Mutable access to the elements; copies them first if the storage is shared.
    pub fn data_mut(&mut self) -> &mut [T] {
        Arc::make_mut(&mut self.data).as_mut_slice()
    }

    /// The elements as an owned vector (no copy when the storage is not shared).
    pub fn into_vec(self) -> Vec<T> {
        Arc::try_unwrap(self.data).unwrap_or_else(|shared| (*shared).clone())
    }

    /// Row-major strides of this tensor.
    pub fn strides(&self) -> Vec<usize> {
        strides(&self.shape)
    }

    /// How many tensors share this storage (1 when this tensor owns it alone).
    pub fn storage_refs(&self) -> usize {
        Arc::strong_count(&self.data)
    }

    /// The same elements under another shape, without copying.
    ///
    /// # Panics
    /// If the element counts differ.
    #[track_caller]
    pub fn reshape(&self, shape: &[usize]) -> Self {
        assert_eq!(
            self.numel(),
            numel(shape),
            "reshape: cannot view shape {:?} as {:?}",
            self.shape,
            shape
        );
        Self {
            data: Arc::clone(&self.data),
            shape: shape.to_vec(),
        }
    }

    /// The element at a multi-index.
    ///
    /// # Panics
    /// If the index has the wrong rank or is out of bounds.
    #[track_caller]
    pub fn at(&self, index: &[usize]) -> T {
        assert_eq!(
            index.len(),
            self.rank(),
            "Tensor::at: index {index:?} for shape {:?}",
            self.shape
        );
        let mut flat = 0;
        for ((&i, &d), s) in index.iter().zip(&self.shape).zip(self.strides()) {
            assert!(
                i < d,
                "Tensor::at: index {index:?} out of bounds for shape {:?}",
                self.shape
            );
            flat += i * s;
        }
        self.data[flat]
    }

    /// The single element of a one-element tensor.
    ///
    /// # Panics
    /// If the tensor does not hold exactly one element.
    #[track_caller]
    pub fn item(&self) -> T {
        assert_eq!(
            self.numel(),
            1,
            "Tensor::item: tensor of shape {:?} is not a single element",
            self.shape
        );
        self.data[0]
    }
}

impl<T: Float> Tensor<T> {
    /// A tensor of zeros.
    pub fn zeros(shape: &[usize]) -> Self {
        Self::full(shape, T::ZERO)
    }

    /// A tensor of ones.
    pub fn ones(shape: &[usize]) -> Self {
        Self::full(shape, T::ONE)
    }

    /// A rank-0 tensor.
    pub fn scalar(value: T) -> Self {
        Self::from_vec(vec![value], &[])
    }

    /// Converts a tensor of `f64` values (rounding where needed).
    pub fn from_f64(shape: &[usize], values: &[f64]) -> Self {
        Self::from_vec(values.iter().map(|&v| T::from_f64(v)).collect(), shape)
    }

    /// Converts to `f64` (exactly).
    pub fn to_f64(&self) -> Tensor<f64> {
        Tensor::from_vec(self.data.iter().map(|v| v.to_f64()).collect(), &self.shape)
    }

    /// Independent standard-normal samples (Box–Muller) drawn from `rng`, scaled by `std`.
    pub fn randn<R: Rng + ?Sized>(shape: &[usize], std: f64, rng: &mut R) -> Self {
        let n = numel(shape);
        let mut out = Vec::with_capacity(n);
        while out.len() < n {
            let u1: f64 = 1.0 - rng.random::<f64>();
            let u2: f64 = rng.random::<f64>();
            let r = (-2.0 * u1.ln()).sqrt();
            let theta = std::f64::consts::TAU * u2;
            out.push(T::from_f64(std * r * theta.cos()));
            if out.len() < n {
                out.push(T::from_f64(std * r * theta.sin()));
            }
        }
        Self::from_vec(out, shape)
    }

    /// Independent samples uniform on `[low, high)` drawn from `rng`.
    pub fn rand_uniform<R: Rng + ?Sized>(
        shape: &[usize],
        low: f64,
        high: f64,
        rng: &mut R,
    ) -> Self {
        Self::from_fn(shape, |_| T::from_f64(rng.random_range(low..high)))
    }

    /// A zero-copy faer view of a rank-2 tensor.
    ///
    /// # Panics
    /// If the tensor is not rank 2.
    #[track_caller]
    pub fn as_mat(&self) -> MatRef<'_, T> {
        assert_eq!(
            self.rank(),
            2,
            "Tensor::as_mat: shape {:?} is not a matrix",
            self.shape
        );
        MatRef::from_row_major_slice(&self.data, self.shape[0], self.shape[1])
    }

    /// A zero-copy mutable faer view of a rank-2 tensor (copy-on-write if shared).
    ///
    /// # Panics
    /// If the tensor is not rank 2.
    #[track_caller]
    pub fn as_mat_mut(&mut self) -> MatMut<'_, T> {
        assert_eq!(
            self.rank(),
            2,
            "Tensor::as_mat_mut: shape {:?} is not a matrix",
            self.shape
        );
        let (r, c) = (self.shape[0], self.shape[1]);
        MatMut::from_row_major_slice_mut(self.data_mut(), r, c)
    }

    /// Whether every element is finite (no NaN, no infinity).
    pub fn all_finite(&self) -> bool {
        self.data.iter().all(|v| v.is_finite())
    }

    /// The largest absolute elementwise difference to another tensor of the same shape.
    ///
    /// # Panics
    /// If the shapes differ.
    #[track_caller]
    pub fn max_abs_diff(&self, other: &Self) -> f64 {
        assert_eq!(
            self.shape, other.shape,
            "max_abs_diff: shapes {:?} and {:?} differ",
            self.shape, other.shape
        );
        self.data
            .iter()
            .zip(other.data.iter())
            .map(|(a, b)| (a.to_f64() - b.to_f64()).abs())
            .fold(0.0, f64::max)
    }
}

impl<T: fmt::Debug> fmt::Debug for Tensor<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const SHOWN: usize = 16;
        write!(f, "Tensor(shape={:?}, data=", self.shape)?;
        let head: Vec<_> = self.data.iter().take(SHOWN).collect();
        write!(f, "{head:?}")?;
        if self.data.len() > SHOWN {
            write!(f, " … {} more", self.data.len() - SHOWN)?;
        }
        write!(f, ")")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reshape_shares_storage() {
        let t = Tensor::<f32>::from_fn(&[2, 3], |i| i as f32);
        let r = t.reshape(&[3, 2]);
        assert_eq!(t.storage_refs(), 2);
        assert_eq!(r.at(&[2, 1]), 5.0);
        assert_eq!(t.as_mat()[(1, 2)], 5.0);
    }

    #[test]
    fn data_mut_copies_on_write() {
        let a = Tensor::<f64>::zeros(&[2]);
        let mut b = a.clone();
        b.data_mut()[0] = 1.0;
        assert_eq!(a.data(), &[0.0, 0.0]);
        assert_eq!(b.data(), &[1.0, 0.0]);
    }

    #[test]
    #[should_panic(expected = "Tensor::from_vec: 5 elements cannot have shape [2, 3]")]
    fn from_vec_names_shape() {
        Tensor::from_vec(vec![0.0f32; 5], &[2, 3]);
    }
}
