//! Output buffers that the worker threads initialise, chunk by chunk, right before they write
//! them: a `vec![0; n]` of a kernel's output (a decoder FFN activation is 11 MB, the bias
//! gradient of spatial attention 1.3 MB) would be zeroed by the calling thread alone while
//! the pool waits, and the zeros would leave the cache before the workers overwrite them.

use std::mem::MaybeUninit;
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::iter::Either;
use rayon::prelude::*;

use crate::element::Float;

/// `len` elements, none initialised yet; every chunk handed out by [`Self::chunks`] must go
/// through [`Chunk::zeroed`] (or [`Chunk::tiled`]) before [`Self::into_vec`]. Sound by
/// construction: each chunk adds the elements it initialised to a counter (one atomic add a
/// chunk; each hand-out starts it again), and `into_vec` panics unless the latest hand-out
/// initialised the whole buffer — whatever the caller did with the iterator (dropped early,
/// `take(1)`, chunks dropped unwritten).
pub struct Output<T> {
    data: Vec<MaybeUninit<T>>,
    initialised: AtomicUsize,
}

/// One chunk of an [`Output`], not yet initialised.
pub struct Chunk<'a, T> {
    data: &'a mut [MaybeUninit<T>],
    initialised: &'a AtomicUsize,
}

impl<T: Float> Output<T> {
    /// A buffer of `len` uninitialised elements.
    pub fn new(len: usize) -> Self {
        let mut data = Vec::with_capacity(len);
        // SAFETY: MaybeUninit needs no initialisation; the capacity is `len`.
        unsafe { data.set_len(len) };
        Self {
            data,
            initialised: AtomicUsize::new(0),
        }
    }

    /// The buffer cut into chunks of `size` (the last may be shorter), or `count` empty chunks
    /// when the buffer is empty (an output nobody asked for), as a parallel iterator (built
    /// by the workers as they go, not up front). Every chunk must be taken: zipped with other
    /// iterators of `count` items and driven to the end.
    ///
    /// # Panics
    /// If a non-empty buffer does not make exactly `count` chunks of `size`.
    pub fn chunks(
        &mut self,
        size: usize,
        count: usize,
    ) -> impl IndexedParallelIterator<Item = Chunk<'_, T>> {
        assert!(
            self.data.is_empty() || (size > 0 && self.data.len().div_ceil(size) == count),
            "Output::chunks: {} elements do not make {count} chunks of {size}",
            self.data.len()
        );
        // Count this hand-out's chunks only: they partition the buffer, so a count equal to
        // its length means every element (earlier hand-outs' borrows have ended).
        *self.initialised.get_mut() = 0;
        let initialised = &self.initialised;
        if self.data.is_empty() || size == 0 {
            Either::Left(rayon::iter::repeat_n((), count).map(move |()| Chunk {
                data: &mut [],
                initialised,
            }))
        } else {
            Either::Right(
                self.data
                    .par_chunks_mut(size)
                    .map(move |data| Chunk { data, initialised }),
            )
        }
    }

    /// The initialised elements.
    ///
    /// # Panics
    /// If some element was never initialised (a bug in the caller; checked, not assumed).
    pub fn into_vec(self) -> Vec<T> {
        let written = self.initialised.load(Ordering::Acquire);
        assert!(
            written == self.data.len(),
            "Output::into_vec: some chunks were never initialised ({written} of {} elements)",
            self.data.len()
        );
        let mut data = std::mem::ManuallyDrop::new(self.data);
        let (ptr, len, cap) = (data.as_mut_ptr(), data.len(), data.capacity());
        // SAFETY: chunks are disjoint (`par_chunks_mut`) and each adds its length to
        // `initialised` only after writing all its elements (`tiled`), so a count equal to
        // the length (checked above) means every element was written; the Acquire load pairs
        // with the Release adds. MaybeUninit<T> has T's layout.
        unsafe { Vec::from_raw_parts(ptr.cast::<T>(), len, cap) }
    }
}

impl<'a, T: Float> Chunk<'a, T> {
    /// The chunk, zeroed (in the calling worker's cache) and ready to be written.
    pub fn zeroed(self) -> &'a mut [T] {
        self.tiled(&[T::ZERO])
    }

    /// The chunk initialised with `pattern` repeated (a bias row, say), ready to be
    /// accumulated into.
    ///
    /// # Panics
    /// If the chunk's length is not a multiple of the pattern's.
    pub fn tiled(self, pattern: &[T]) -> &'a mut [T] {
        let data = self.data;
        assert!(
            !pattern.is_empty() && data.len().is_multiple_of(pattern.len()),
            "Chunk::tiled: {} elements are not whole copies of a {}-element pattern",
            data.len(),
            pattern.len()
        );
        if let [value] = pattern {
            data.iter_mut().for_each(|x| {
                x.write(*value);
            });
        } else {
            for run in data.chunks_exact_mut(pattern.len()) {
                for (x, &v) in run.iter_mut().zip(pattern) {
                    x.write(v);
                }
            }
        }
        self.initialised.fetch_add(data.len(), Ordering::Release);
        // SAFETY: every element was just written.
        unsafe { &mut *(data as *mut [MaybeUninit<T>] as *mut [T]) }
    }
}

/// A chunk of an [`Output`] seen as `rows` rows and written one block of columns at a time,
/// left to right, each column exactly once (see [`Chunk::by_columns`]).
pub struct ColumnWriter<'a, T> {
    data: &'a mut [MaybeUninit<T>],
    initialised: &'a AtomicUsize,
    rows: usize,
    /// Columns written so far: the next block starts here.
    next: usize,
}

impl<'a, T: Float> Chunk<'a, T> {
    /// The chunk as `rows` rows, to be written by [`ColumnWriter::put`] block by block
    /// instead of zeroed and then overwritten (a kernel that makes each head's columns of
    /// every row in a scratch would otherwise write the whole chunk twice).
    ///
    /// # Panics
    /// If `rows` does not divide the chunk (0 rows only for an empty chunk).
    #[track_caller]
    pub fn by_columns(self, rows: usize) -> ColumnWriter<'a, T> {
        assert!(
            self.data.is_empty() || (rows > 0 && self.data.len().is_multiple_of(rows)),
            "Chunk::by_columns: {} elements are not {rows} rows",
            self.data.len()
        );
        ColumnWriter {
            data: self.data,
            initialised: self.initialised,
            // An empty chunk has no columns, whatever its rows.
            rows: rows.max(1),
            next: 0,
        }
    }
}

impl<'a, T: Float> ColumnWriter<'a, T> {
    /// Writes the next `block.len() / rows` columns of every row from `block` (`[rows,
    /// columns]`, row-major).
    ///
    /// # Panics
    /// If `block` is not whole rows, or holds more columns than are left.
    #[track_caller]
    pub fn put(&mut self, block: &[T]) {
        let (rows, width) = (self.rows, self.data.len() / self.rows);
        assert!(
            block.len().is_multiple_of(rows) && self.next + block.len() / rows <= width,
            "ColumnWriter::put: {} elements are not whole rows of the {} columns left of {rows} rows",
            block.len(),
            width - self.next
        );
        let columns = block.len() / rows;
        if columns == 16 {
            // The model's head width: fixed-size rows the compiler turns into vector moves.
            for (r, src) in block.chunks_exact(16).enumerate() {
                let dst: &mut [MaybeUninit<T>; 16] = (&mut self.data[r * width + self.next..]
                    [..16])
                    .try_into()
                    .expect("16 columns");
                for (d, &x) in dst.iter_mut().zip(src) {
                    d.write(x);
                }
            }
        } else if columns > 0 {
            for (r, src) in block.chunks_exact(columns).enumerate() {
                let dst = &mut self.data[r * width + self.next..][..columns];
                for (d, &x) in dst.iter_mut().zip(src) {
                    d.write(x);
                }
            }
        }
        self.next += columns;
    }

    /// The written chunk.
    ///
    /// # Panics
    /// If some columns were never put.
    #[track_caller]
    pub fn finish(self) -> &'a mut [T] {
        let width = self.data.len() / self.rows;
        assert!(
            self.next == width,
            "ColumnWriter::finish: {} of {width} columns written",
            self.next
        );
        self.initialised
            .fetch_add(self.data.len(), Ordering::Release);
        // SAFETY: blocks were put left to right with no gap (each starts at `next`) and
        // each wrote its columns of every row, so `next == width` means every element of
        // `data` was written.
        unsafe { &mut *(self.data as *mut [MaybeUninit<T>] as *mut [T]) }
    }
}

/// A vector of `len` elements made chunk by chunk (`chunk` elements each, the last maybe
/// shorter): `fill(index, chunk)` gets each chunk zeroed and writes it, on the rayon pool
/// when `parallel`, else in order on the calling thread. Chunks are fixed by `len` and
/// `chunk`, so results do not depend on the thread count.
pub fn filled<T: Float>(
    len: usize,
    chunk: usize,
    parallel: bool,
    fill: impl Fn(usize, &mut [T]) + Sync,
) -> Vec<T> {
    filled_from(&[T::ZERO], len, chunk, parallel, fill)
}

/// [`filled`] with each chunk initialised to `pattern` repeated instead of zeros (`chunk`
/// and `len` multiples of its length).
pub fn filled_from<T: Float>(
    pattern: &[T],
    len: usize,
    chunk: usize,
    parallel: bool,
    fill: impl Fn(usize, &mut [T]) + Sync,
) -> Vec<T> {
    if len == 0 {
        return Vec::new();
    }
    let chunk = chunk.max(1);
    let mut out = Output::new(len);
    let chunks = out.chunks(chunk, len.div_ceil(chunk));
    if parallel {
        chunks
            .enumerate()
            .for_each(|(i, c)| fill(i, c.tiled(pattern)));
    } else {
        // The same chunks in order on this thread (no pool hand-off for small outputs).
        chunks
            .with_min_len(usize::MAX)
            .enumerate()
            .for_each(|(i, c)| fill(i, c.tiled(pattern)));
    }
    out.into_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_cover_the_buffer_and_come_back_as_written() {
        let mut out = Output::<f64>::new(10);
        out.chunks(4, 3).enumerate().for_each(|(i, chunk)| {
            let c = chunk.zeroed();
            assert!(c.iter().all(|&x| x == 0.0));
            c.iter_mut().for_each(|x| *x = i as f64);
        });
        assert_eq!(
            out.into_vec(),
            [0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 2.0, 2.0]
        );
        let mut empty = Output::<f32>::new(0);
        assert_eq!(empty.chunks(4, 3).count(), 3);
        assert!(empty.into_vec().is_empty());
    }

    #[test]
    fn filled_gives_the_same_vector_in_parallel_and_in_order() {
        let fill = |i: usize, c: &mut [f32]| {
            for (j, x) in c.iter_mut().enumerate() {
                *x = (i * 100 + j) as f32;
            }
        };
        let a = filled(1000, 64, true, fill);
        let b = filled(1000, 64, false, fill);
        assert_eq!(a, b);
        assert_eq!((a[0], a[65], a[999]), (0.0, 101.0, 1539.0));
        assert!(filled::<f64>(0, 8, true, |_, _| {}).is_empty());
        let rows = filled_from(&[1.0, 2.0, 3.0], 12, 6, true, |_, _| {});
        assert_eq!(rows, [1.0, 2.0, 3.0].repeat(4));
    }

    /// Every row of a tiled chunk is the pattern, for short and long patterns and chunks of
    /// one row to many.
    #[test]
    fn tiled_chunks_repeat_the_pattern_in_every_row() {
        for p in [2, 7, 64, 1500] {
            let pattern: Vec<f32> = (0..p).map(|j| j as f32 * 0.5 - 3.0).collect();
            for rows in [1, 3, 300] {
                let mut out = Output::<f32>::new(p * rows);
                out.chunks(p * rows, 1).for_each(|chunk| {
                    chunk.tiled(&pattern);
                });
                assert_eq!(
                    out.into_vec(),
                    pattern.repeat(rows),
                    "pattern {p}, rows {rows}"
                );
            }
        }
    }

    #[test]
    fn column_blocks_land_in_their_columns_of_every_row() {
        for block in [1, 3, 16] {
            let (rows, blocks) = (5, 4);
            let width = block * blocks;
            let mut out = Output::<f32>::new(2 * rows * width);
            out.chunks(rows * width, 2)
                .enumerate()
                .for_each(|(i, chunk)| {
                    let mut w = chunk.by_columns(rows);
                    for b in 0..blocks {
                        let part: Vec<f32> = (0..rows * block)
                            .map(|e| {
                                (i * 10_000 + (e / block) * 100 + b * block + e % block) as f32
                            })
                            .collect();
                        w.put(&part);
                    }
                    w.finish();
                });
            let want: Vec<f32> = (0..2 * rows * width)
                .map(|e| {
                    let (i, r, c) = (e / (rows * width), (e / width) % rows, e % width);
                    (i * 10_000 + r * 100 + c) as f32
                })
                .collect();
            assert_eq!(out.into_vec(), want, "blocks of {block} columns");
        }
    }

    #[test]
    #[should_panic(expected = "2 of 3 columns written")]
    fn a_column_block_never_put_is_caught() {
        let mut out = Output::<f32>::new(6);
        out.chunks(6, 1).for_each(|chunk| {
            let mut w = chunk.by_columns(2);
            w.put(&[1.0, 2.0, 3.0, 4.0]);
            w.finish();
        });
    }

    #[test]
    #[should_panic(expected = "never initialised")]
    fn a_writer_dropped_unfinished_initialises_nothing() {
        let mut out = Output::<f32>::new(4);
        out.chunks(4, 1).for_each(|chunk| {
            let mut w = chunk.by_columns(2);
            w.put(&[1.0, 2.0, 3.0, 4.0]);
        });
        out.into_vec();
    }

    #[test]
    #[should_panic(expected = "not whole rows")]
    fn a_block_past_the_last_column_is_caught() {
        let mut out = Output::<f32>::new(4);
        out.chunks(4, 1).for_each(|chunk| {
            let mut w = chunk.by_columns(2);
            w.put(&[1.0, 2.0]);
            w.put(&[1.0, 2.0, 3.0, 4.0]);
        });
    }

    #[test]
    #[should_panic(expected = "never initialised")]
    fn an_untouched_chunk_is_caught() {
        let mut out = Output::<f32>::new(8);
        out.chunks(4, 2).enumerate().for_each(|(i, chunk)| {
            if i == 0 {
                chunk.zeroed();
            }
        });
        out.into_vec();
    }

    /// A caller that stops driving the chunks early (here `take(1)`: the other chunks are
    /// never even made) cannot get uninitialised memory out of the safe API.
    #[test]
    #[should_panic(expected = "4 of 12 elements")]
    fn chunks_never_made_are_caught() {
        let mut out = Output::<f32>::new(12);
        out.chunks(4, 3).take(1).for_each(|chunk| {
            chunk.zeroed();
        });
        out.into_vec();
    }

    /// Two partial hand-outs whose counts add up to the length still leave elements
    /// unwritten: only the latest hand-out counts.
    #[test]
    #[should_panic(expected = "8 of 12 elements")]
    fn partial_hand_outs_do_not_add_up() {
        let mut out = Output::<f32>::new(12);
        out.chunks(4, 3).take(1).for_each(|chunk| {
            chunk.zeroed();
        });
        out.chunks(8, 2).take(1).for_each(|chunk| {
            chunk.zeroed();
        });
        out.into_vec();
    }
}
