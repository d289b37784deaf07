//! A row-major block inside a larger buffer: how the attention kernel reads one head's rows
//! of `q`, `k`, `v`, `o` and `dO`, packed as the projections wrote them (`[batch, L, heads ·
//! d_head]`, rows `heads · d_head` apart) or contiguous in a pair's scratch (rows `d_head`
//! apart): no copy either way.

use autograd::Float;
use faer::MatRef;

/// Rows `0..rows` of `cols` elements, row `i` at `data[i · stride..]`.
#[derive(Clone, Copy)]
pub struct Rows<'a, T> {
    data: &'a [T],
    /// Number of rows.
    pub rows: usize,
    /// Elements per row.
    pub cols: usize,
    /// Elements from one row's start to the next.
    pub stride: usize,
}

impl<'a, T: Float> Rows<'a, T> {
    /// The block starting at `data[0]`.
    ///
    /// # Panics
    /// If `data` is too short for the block or rows overlap.
    #[track_caller]
    pub fn new(data: &'a [T], rows: usize, cols: usize, stride: usize) -> Self {
        assert!(stride >= cols, "Rows: stride {stride} < row width {cols}");
        let len = if rows == 0 {
            0
        } else {
            (rows - 1) * stride + cols
        };
        assert!(
            data.len() >= len,
            "Rows: {rows} rows of {cols} at stride {stride} need {len} elements, have {}",
            data.len()
        );
        Self {
            data: &data[..len],
            rows,
            cols,
            stride,
        }
    }

    /// Row `i`.
    #[inline]
    pub fn row(&self, i: usize) -> &'a [T] {
        &self.data[i * self.stride..][..self.cols]
    }

    /// The elements from row 0's start to the last row's end (`stride`-spaced rows).
    #[inline]
    pub fn raw(&self) -> &'a [T] {
        self.data
    }

    /// The block as a faer matrix view.
    #[inline]
    pub fn mat(&self) -> MatRef<'a, T> {
        if self.rows == 0 {
            return MatRef::from_row_major_slice(&self.data[..0], 0, self.cols);
        }
        MatRef::from_row_major_slice_with_stride(self.data, self.rows, self.cols, self.stride)
    }
}
