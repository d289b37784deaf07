//! Shape and data-movement ops.

use std::sync::Arc;

use crate::element::Float;
use crate::kernels::layout::{concat, cumsum, gather, index_select, narrow, permute, select};
use crate::kernels::reduce::broadcast_to;
use crate::op::Op;
use crate::shape::{broadcast_shapes, normalize_axis, numel};
use crate::tensor::Tensor;
use crate::var::Var;

impl<T: Float> Var<T> {
    /// The same elements under another shape. One dimension may be `usize::MAX`, meaning
    /// "whatever is left".
    ///
    /// # Panics
    /// If the element counts differ.
    #[track_caller]
    pub fn reshape(&self, shape: &[usize]) -> Var<T> {
        let shape = resolve_wildcard(self.shape(), shape);
        let value = self.value().reshape(&shape);
        self.tape().record(&[self], value, || Op::Reshape {
            in_shape: self.shape().to_vec(),
        })
    }

    /// Inserts a size-1 dimension at `axis` (`0..=rank`, negative counts from the end).
    ///
    /// # Panics
    /// If the axis is out of range.
    #[track_caller]
    pub fn unsqueeze(&self, axis: isize) -> Var<T> {
        let axis = normalize_axis("unsqueeze", axis, self.rank() + 1);
        let mut shape = self.shape().to_vec();
        shape.insert(axis, 1);
        self.reshape(&shape)
    }

    /// Reorders dimensions: output dimension `i` is input dimension `perm[i]`.
    ///
    /// # Panics
    /// If `perm` is not a permutation of the axes.
    #[track_caller]
    pub fn permute(&self, perm: &[usize]) -> Var<T> {
        let value = permute(self.value(), perm);
        self.tape().record(&[self], value, || Op::Permute {
            perm: perm.to_vec(),
        })
    }

    /// Swaps two dimensions.
    ///
    /// # Panics
    /// If an axis is out of range.
    #[track_caller]
    pub fn transpose(&self, a: isize, b: isize) -> Var<T> {
        let a = normalize_axis("transpose", a, self.rank());
        let b = normalize_axis("transpose", b, self.rank());
        let mut perm: Vec<usize> = (0..self.rank()).collect();
        perm.swap(a, b);
        self.permute(&perm)
    }

    /// Elements `start..start + len` along `axis`.
    ///
    /// # Panics
    /// If the axis is out of range or the range exceeds it.
    #[track_caller]
    pub fn narrow(&self, axis: isize, start: usize, len: usize) -> Var<T> {
        let axis = normalize_axis("narrow", axis, self.rank());
        let value = narrow(self.value(), axis, start, len);
        self.tape().record(&[self], value, || Op::Narrow {
            axis,
            start,
            full: self.shape()[axis],
        })
    }

    /// Joins vars along `axis`; every other dimension must agree.
    ///
    /// # Panics
    /// If `parts` is empty or the shapes disagree off the axis.
    #[track_caller]
    pub fn concat(parts: &[&Var<T>], axis: isize) -> Var<T> {
        assert!(!parts.is_empty(), "concat: no tensors to join");
        let axis = normalize_axis("concat", axis, parts[0].rank());
        let values: Vec<&Tensor<T>> = parts.iter().map(|p| p.value()).collect();
        let value = concat(&values, axis);
        parts[0].tape().record(parts, value, || Op::Concat {
            axis,
            sizes: parts.iter().map(|p| p.shape()[axis]).collect(),
        })
    }

    /// Stacks same-shape vars along a new axis.
    ///
    /// # Panics
    /// If `parts` is empty or the shapes differ.
    #[track_caller]
    pub fn stack(parts: &[&Var<T>], axis: isize) -> Var<T> {
        assert!(!parts.is_empty(), "stack: no tensors to stack");
        for p in parts {
            assert_eq!(
                p.shape(),
                parts[0].shape(),
                "stack: shapes {:?} and {:?} differ",
                p.shape(),
                parts[0].shape()
            );
        }
        let lifted: Vec<Var<T>> = parts.iter().map(|p| p.unsqueeze(axis)).collect();
        let refs: Vec<&Var<T>> = lifted.iter().collect();
        let axis = normalize_axis("stack", axis, parts[0].rank() + 1) as isize;
        Var::concat(&refs, axis)
    }

    /// Materialises the broadcast of this var to `shape` (NumPy rules).
    ///
    /// # Panics
    /// If the shape does not broadcast to `shape`.
    #[track_caller]
    pub fn broadcast_to(&self, shape: &[usize]) -> Var<T> {
        let value = broadcast_to(self.value(), shape);
        self.tape().record(&[self], value, || Op::BroadcastTo {
            in_shape: self.shape().to_vec(),
        })
    }

    /// Entries `indices` along `axis`, in that order (repeats allowed).
    ///
    /// # Panics
    /// If the axis or an index is out of range.
    #[track_caller]
    pub fn index_select(&self, axis: isize, indices: &[usize]) -> Var<T> {
        let axis = normalize_axis("index_select", axis, self.rank());
        let value = index_select(self.value(), axis, indices);
        self.tape().record(&[self], value, || Op::IndexSelect {
            axis,
            indices: Arc::new(indices.to_vec()),
            len: self.shape()[axis],
        })
    }

    /// PyTorch `gather`: `out[p] = self[p with the axis coordinate replaced by index[p]]`.
    /// The output has the index's shape.
    ///
    /// # Panics
    /// If ranks differ, the index does not fit the input or an index is out of range.
    #[track_caller]
    pub fn gather(&self, axis: isize, index: &Tensor<usize>) -> Var<T> {
        let axis = normalize_axis("gather", axis, self.rank());
        let value = gather(self.value(), axis, index);
        self.tape().record(&[self], value, || Op::Gather {
            axis,
            index: index.clone(),
            in_shape: self.shape().to_vec(),
        })
    }

    /// Elementwise `cond ? a : b`, all three broadcast together.
    ///
    /// # Panics
    /// If the shapes do not broadcast.
    #[track_caller]
    pub fn where_cond(cond: &Tensor<bool>, a: &Var<T>, b: &Var<T>) -> Var<T> {
        let shape = broadcast_shapes(a.shape(), b.shape())
            .and_then(|ab| broadcast_shapes(&ab, cond.shape()));
        let Some(shape) = shape else {
            panic!(
                "where: shapes cond {:?}, a {:?} and b {:?} do not broadcast",
                cond.shape(),
                a.shape(),
                b.shape()
            )
        };
        let value = select(cond, a.value(), b.value(), &shape);
        a.tape().record(&[a, b], value, || Op::Where {
            cond: cond.clone(),
            a_shape: a.shape().to_vec(),
            b_shape: b.shape().to_vec(),
        })
    }

    /// Replaces elements where `mask` is true with `fill` (no gradient flows there).
    ///
    /// # Panics
    /// If the mask does not broadcast to this var's shape.
    #[track_caller]
    pub fn masked_fill(&self, mask: &Tensor<bool>, fill: T) -> Var<T> {
        let fill = self.constant_like(Tensor::scalar(fill));
        let out = Var::where_cond(mask, &fill, self);
        assert_eq!(
            out.shape(),
            self.shape(),
            "masked_fill: mask {:?} does not broadcast to {:?}",
            mask.shape(),
            self.shape()
        );
        out
    }

    /// Inclusive cumulative sum along `axis`.
    ///
    /// # Panics
    /// If the axis is out of range.
    #[track_caller]
    pub fn cumsum(&self, axis: isize) -> Var<T> {
        let axis = normalize_axis("cumsum", axis, self.rank());
        let value = cumsum(self.value(), axis, false);
        self.tape().record(&[self], value, || Op::Cumsum { axis })
    }
}

/// Replaces one `usize::MAX` entry of `shape` by the size that makes the counts agree.
#[track_caller]
fn resolve_wildcard(from: &[usize], shape: &[usize]) -> Vec<usize> {
    let wild: Vec<usize> = (0..shape.len())
        .filter(|&i| shape[i] == usize::MAX)
        .collect();
    match wild.as_slice() {
        [] => shape.to_vec(),
        [w] => {
            let known: usize = shape.iter().filter(|&&d| d != usize::MAX).product();
            let total = numel(from);
            assert!(
                known > 0 && total.is_multiple_of(known),
                "reshape: cannot view shape {from:?} as {shape:?}"
            );
            let mut out = shape.to_vec();
            out[*w] = total / known;
            out
        }
        _ => panic!("reshape: more than one inferred dimension in {shape:?}"),
    }
}
