//! The fused kernel's work on one (batch, head) pair: forward and backward of
//! `softmax(scale · Q Kᵀ + B, mask) V` for that pair's rows, wherever they live
//! ([`Place`]), into contiguous per-pair outputs.
//!
//! Forward: `S = scale·Q Kᵀ` into a per-thread scratch block; per row, bias, mask and
//! maximum in one pass; then the exponentials and row sums — for short rows (< 32 keys) one
//! vectorised exp over the whole block, for long rows a fused exp-and-sum per row — and
//! `O = P V`, each output row scaled by its `1/sum` afterwards. The output and two numbers
//! per row (maximum and `1/sum`) are saved, and on the AVX2 path the exponentials too
//! ([`kept_exps`]). Backward recomputes `P = exp(S − max)·inv` (or scales the kept
//! exponentials by `inv`) instead of storing every probability matrix, then `dP = dO Vᵀ`,
//! `dS = P ⊙ (dP − rowsum(dO ⊙ O))`, `dV = Pᵀ dO`, `dQ = scale·dS K`, `dK = scale·dSᵀ Q`
//! and `dB = dS`. Which code computes the products is the pair's [`Path`]: in f32 at the
//! model's head width (16) with up to 64 keys (the model's temporal, decoder and spatial
//! attention) the AVX-512 kernels of [`super::avx512`] where the CPU has them (pairs of at
//! most 8 keys there take the AVX2 kernels, `Path::of`); on a CPU
//! with AVX2 and FMA but no AVX-512, pairs of at most 256 keys at that width run whole in
//! `super::pair_avx2` (the same bits); otherwise pairs with at most `small::LANES` keys take
//! [`small`]'s register-blocked loops and longer ones faer, whose small-matrix path spends
//! most of its time packing such short blocks (docs/benchmarks.md).

use autograd::Float;
use autograd::kernels::reduce::sum_slice;
use autograd::shape::broadcast_strides;

#[cfg(target_arch = "x86_64")]
use super::path::{Avx512Cpu, avx512_c_b, f32s, f32s_mut};
use super::path::{Path, a_bt, gemm, mat};
use super::rows::Rows;
use super::small;

/// Dot product with eight independent accumulators (vectorises; fixed order).
#[inline]
pub(super) fn dot<T: Float>(a: &[T], b: &[T]) -> T {
    let mut acc = [T::ZERO; 8];
    let mut ca = a.chunks_exact(8);
    let mut cb = b.chunks_exact(8);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut tail = T::ZERO;
    for (&x, &y) in ca.remainder().iter().zip(cb.remainder()) {
        tail += x * y;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// Maximum of a row with eight independent lanes (vectorises); `-inf` if empty.
#[inline]
fn row_max<T: Float>(s: &[T]) -> T {
    let mut acc = [T::NEG_INFINITY; 8];
    let mut chunks = s.chunks_exact(8);
    for c in &mut chunks {
        for l in 0..8 {
            acc[l] = acc[l].max(c[l]);
        }
    }
    let tail = chunks
        .remainder()
        .iter()
        .copied()
        .fold(T::NEG_INFINITY, T::max);
    let a = [
        acc[0].max(acc[4]),
        acc[1].max(acc[5]),
        acc[2].max(acc[6]),
        acc[3].max(acc[7]),
    ];
    a[0].max(a[2]).max(a[1].max(a[3])).max(tail)
}

/// Where the bias and the mask of pair `(b, h)`, row `i`, column `j` live.
#[derive(Clone)]
pub struct Broadcast {
    strides: Vec<usize>,
}

impl Broadcast {
    /// Strides of a tensor of `shape` broadcast to `full` (`[batch, heads, Lq, Lk]`).
    pub fn new(shape: &[usize], full: &[usize; 4]) -> Self {
        Self {
            strides: broadcast_strides(shape, full),
        }
    }

    #[inline]
    pub(super) fn row(&self, b: usize, h: usize, i: usize) -> usize {
        b * self.strides[0] + h * self.strides[1] + i * self.strides[2]
    }

    #[inline]
    pub(super) fn col(&self) -> usize {
        self.strides[3]
    }

    /// Whether every query row of a pair reads the same mask or bias row (a key-padding
    /// mask, broadcast over the query axis).
    #[inline]
    pub(super) fn rows_repeat(&self) -> bool {
        self.strides[2] == 0
    }

    /// Whether each pair's `[lq, lk]` block is one contiguous row-major run.
    #[inline]
    fn pair_blocks_contiguous(&self, lq: usize, lk: usize) -> bool {
        self.col() == 1 && (lq <= 1 || self.strides[2] == lk)
    }
}

/// Where one operand's rows of pair `(b, h)` start, and how far apart rows are (elements).
#[derive(Clone, Copy, Debug)]
pub struct Place {
    base: usize,
    batch: usize,
    head: usize,
    /// Elements from one row to the next.
    pub row: usize,
}

impl Place {
    /// Heads packed in each token's row, as a projection writes them: token `i` of batch
    /// item `b` is `row` elements wide, and head `h` sits at `base + h·d_head` in it.
    pub fn packed(base: usize, len: usize, row: usize, d_head: usize) -> Self {
        Self {
            base,
            batch: len * row,
            head: d_head,
            row,
        }
    }

    /// Offset of pair `(b, h)`'s first row.
    #[inline]
    pub fn at(&self, b: usize, h: usize) -> usize {
        self.base + b * self.batch + h * self.head
    }

    /// Batch item `b`'s whole block of rows, every head and (for keys and values packed in
    /// one buffer) both operands: `(start, len)` in elements.
    #[inline]
    pub fn item(&self, b: usize) -> (usize, usize) {
        (b * self.batch, self.batch)
    }
}

/// Everything the pairs read.
pub struct Problem<'a, T> {
    /// The buffer holding every pair's query rows.
    pub q: &'a [T],
    /// The buffer holding every pair's key rows.
    pub k: &'a [T],
    /// The buffer holding every pair's value rows (may be `k`'s, packed after the keys).
    pub v: &'a [T],
    /// Where `q` (and the output `o`, and its gradient) rows are.
    pub q_at: Place,
    /// Where the key rows are in `k`.
    pub k_at: Place,
    /// Where the value rows are in `v`.
    pub v_at: Place,
    /// The additive bias and how it broadcasts to `[batch, heads, Lq, Lk]`.
    pub bias: Option<(&'a [T], &'a Broadcast)>,
    /// The exclusion mask (`true` = excluded) and how it broadcasts.
    pub mask: Option<(&'a [bool], &'a Broadcast)>,
    /// `[batch, heads, Lq, Lk, d_head]`.
    pub dims: [usize; 5],
    /// `1/√d_head`.
    pub scale: T,
}

/// Per-thread scratch: two `[Lq, Lk]` blocks (scores/probabilities and their gradient),
/// and for the small path the packed operands.
pub struct PairScratch<T> {
    /// Scores and probabilities (`[Lq, Lk]`; transposed blocks on the AVX2 path).
    pub(super) block: Vec<T>,
    /// Their gradient (likewise).
    pub(super) block2: Vec<T>,
    /// Per query row: `1/Σ`.
    pub(super) row_scale: Vec<T>,
    /// `Kᵀ` and `Vᵀ` for the AVX-512 path (16-key panels) or the small path (padded to
    /// `LANES` columns, `[dh, LANES]`; the padding lanes stay zero: a scratch serves one
    /// call, so one shape); on the AVX2 path `kt` holds `Qᵀ` or `dOᵀ` (`[16, 16]`).
    pub(super) kt: Vec<T>,
    vt: Vec<T>,
    /// Small path: K, V, Q and dO with rows padded to a multiple of `LANES`.
    kp: Vec<T>,
    vp: Vec<T>,
    qp: Vec<T>,
    dop: Vec<T>,
    /// Small path: `Pᵀ` and `dSᵀ` (`[Lk, Lq]`).
    pt: Vec<T>,
    dst: Vec<T>,
}

impl<T: Float> PairScratch<T> {
    /// Scratch for pairs of `dims` (`[batch, heads, Lq, Lk, d_head]`) on this CPU's path.
    pub fn new(dims: [usize; 5]) -> Self {
        Self::for_path(dims, Path::of::<T>(dims[3], dims[4]))
    }

    /// Scratch for pairs of `dims` on `path`.
    pub(super) fn for_path(dims: [usize; 5], path: Path) -> Self {
        let [_, _, lq, lk, dh] = dims;
        let z = |n: usize| vec![T::ZERO; if path == Path::Small { n } else { 0 }];
        // `Kᵀ` and `Vᵀ`: the AVX-512 path's 16-key panels (`[Lk/16 rounded up, 16, 16]`),
        // the small path's padded `[dh, LANES]`, nothing for faer.
        let transposed = match path {
            Path::Avx512(_) => lk.div_ceil(16) * 256,
            Path::Small => dh * small::LANES,
            // `Qᵀ` (and `dOᵀ`) of a block of sixteen queries.
            #[cfg(target_arch = "x86_64")]
            Path::Avx2(_) => super::avx2::WIDTH * super::avx2::BLOCK,
            _ => 0,
        };
        // The AVX2 path keeps the blocks transposed, sixteen query lanes a key row.
        let block = match path {
            #[cfg(target_arch = "x86_64")]
            Path::Avx2(_) => lq.div_ceil(super::avx2::BLOCK) * lk * super::avx2::BLOCK,
            _ => lq * lk,
        };
        // Row copies are only needed when dh is not a multiple of the lane count.
        let dhp = if small::padded(dh) == dh {
            0
        } else {
            small::padded(dh)
        };
        Self {
            block: vec![T::ZERO; block],
            block2: vec![T::ZERO; block],
            row_scale: vec![T::ZERO; lq],
            kt: vec![T::ZERO; transposed],
            vt: vec![T::ZERO; transposed],
            kp: z(lk * dhp),
            vp: z(lk * dhp),
            qp: z(lq * dhp),
            dop: z(lq * dhp),
            pt: z(lk * lq),
            dst: z(lk * lq),
        }
    }
}

/// Rows shorter than this take the whole-block exp path in forward.
pub(super) const SHORT_ROW: usize = 32;

impl<'a, T: Float> Problem<'a, T> {
    /// Pair `(b, h)`'s query, key and value rows.
    #[inline]
    pub(super) fn blocks(&self, b: usize, h: usize) -> (Rows<'a, T>, Rows<'a, T>, Rows<'a, T>) {
        let [_, _, lq, lk, dh] = self.dims;
        (
            Rows::new(&self.q[self.q_at.at(b, h)..], lq, dh, self.q_at.row),
            Rows::new(&self.k[self.k_at.at(b, h)..], lk, dh, self.k_at.row),
            Rows::new(&self.v[self.v_at.at(b, h)..], lk, dh, self.v_at.row),
        )
    }

    /// Pair `(b, h)`'s rows of a tensor laid out like `q` (the output and its gradient).
    #[inline]
    pub(super) fn like_q(&self, data: &'a [T], b: usize, h: usize) -> Rows<'a, T> {
        let [_, _, lq, _, dh] = self.dims;
        Rows::new(&data[self.q_at.at(b, h)..], lq, dh, self.q_at.row)
    }

    /// Adds the bias to the whole `[Lq, Lk]` score block of pair `(b, h)` when the pair's
    /// bias is one contiguous block (a full `[batch, heads, Lq, Lk]` bias, as the model's
    /// `b_ij` and `c_kl` are): one vectorised pass instead of one per row. Returns whether
    /// it did; if not, [`Self::adjust_row`] adds the bias row by row.
    #[inline]
    fn add_bias_block(&self, b: usize, h: usize, s: &mut [T]) -> bool {
        let [_, _, lq, lk, _] = self.dims;
        let Some((bias, at)) = self.bias else {
            return false;
        };
        if !at.pair_blocks_contiguous(lq, lk) {
            return false;
        }
        let base = at.row(b, h, 0);
        s.iter_mut()
            .zip(&bias[base..base + lq * lk])
            .for_each(|(x, &v)| *x += v);
        true
    }

    /// Adds the bias to a row of scaled scores (unless `bias_done`), sets masked entries to
    /// `-inf` and returns the row maximum.
    #[inline(always)]
    fn adjust_row(&self, b: usize, h: usize, i: usize, s: &mut [T], bias_done: bool) -> T {
        let lk = self.dims[3];
        if let Some((bias, at)) = self.bias.filter(|_| !bias_done) {
            let (base, step) = (at.row(b, h, i), at.col());
            if step == 1 {
                s.iter_mut()
                    .zip(&bias[base..base + lk])
                    .for_each(|(x, &b)| *x += b);
            } else {
                s.iter_mut()
                    .enumerate()
                    .for_each(|(j, x)| *x += bias[base + j * step]);
            }
        }
        if let Some((mask, at)) = self.mask {
            let (base, step) = (at.row(b, h, i), at.col());
            for (j, x) in s.iter_mut().enumerate() {
                if mask[base + j * step] {
                    *x = T::NEG_INFINITY;
                }
            }
        }
        row_max(s)
    }

    /// What the fused AVX-512 score kernels need for pair `(b, h)` — its bias block and the
    /// keys excluded for every query row as bits (key `j` = bit `j`) — when they apply:
    /// `path` is AVX-512, rows are long (32–64 keys), the bias (if any) is one contiguous
    /// block per pair (as the model's `b_ij` and `c_kl`) and the mask (if any) is the same for
    /// every query row (a key-padding mask, as the model's). `None` sends the pair down the
    /// generic code.
    #[cfg(target_arch = "x86_64")]
    #[inline]
    fn fused_terms(
        &self,
        path: Path,
        (b, h): (usize, usize),
    ) -> Option<(Avx512Cpu, super::avx512::ScoreTerms<'a>)> {
        let [_, _, lq, lk, _] = self.dims;
        // Short rows (the model's 8 and 12 keys) are faster with the generic code's one exp
        // over the whole block than with a row's horizontal maximum and sum.
        let Path::Avx512(cpu) = path else {
            return None;
        };
        if lk < SHORT_ROW {
            return None;
        }
        let bias = match self.bias {
            None => None,
            Some((bias, at)) if at.pair_blocks_contiguous(lq, lk) => {
                let base = at.row(b, h, 0);
                Some(f32s(&bias[base..base + lq * lk]))
            }
            Some(_) => return None,
        };
        let excluded = match self.mask {
            None => 0,
            Some((_, at)) if lq > 1 && !at.rows_repeat() => return None,
            Some((mask, at)) => {
                let (base, step) = (at.row(b, h, 0), at.col());
                (0..lk)
                    .filter(|&j| mask[base + j * step])
                    .fold(0, |bits, j| bits | 1 << j)
            }
        };
        Some((
            cpu,
            super::avx512::ScoreTerms {
                alpha: f32s(std::slice::from_ref(&self.scale))[0],
                bias,
                excluded,
            },
        ))
    }

    /// The fused score kernels' operands for pair `(b, h)`: its query rows as `(data, rows,
    /// stride)`, and its keys written into `kt` as 16-key panels of `Kᵀ` with the key count.
    #[cfg(target_arch = "x86_64")]
    #[allow(clippy::type_complexity)]
    fn fused_operands<'k>(
        &self,
        _cpu: Avx512Cpu,
        (b, h): (usize, usize),
        kt: &'k mut [T],
    ) -> ((&'a [f32], usize, usize), (&'k [f32], usize)) {
        let (qs, ks, _) = self.blocks(b, h);
        let kt = f32s_mut(kt);
        // SAFETY: the `Avx512Cpu` token exists only on a CPU with AVX-512F; the kernel
        // checks its slice bounds.
        unsafe { super::avx512::transpose_panels(f32s(ks.raw()), ks.rows, ks.stride, kt) };
        ((f32s(qs.raw()), qs.rows, qs.stride), (kt, ks.rows))
    }

    /// Softmax numerators of pair `(b, h)`'s scores `p` (bias added if `bias_done`): per row
    /// the maximum into `stats[2i]`, `p` replaced by `e^(s − max)` and `inv[i] = 1/Σ` (a
    /// row with every key masked: zeros, `-inf` and 0).
    fn numerators(
        &self,
        b: usize,
        h: usize,
        bias_done: bool,
        p: &mut [T],
        stats: &mut [T],
        inv: &mut [T],
    ) {
        let lk = self.dims[3];
        if lk < SHORT_ROW {
            // Short rows: shift every row by its maximum, one exp over the whole block (full
            // vector lanes instead of a padded tail per row), then the row sums.
            for (i, row) in p.chunks_exact_mut(lk).enumerate() {
                let max = self.adjust_row(b, h, i, row, bias_done);
                stats[2 * i] = max;
                if max == T::NEG_INFINITY {
                    row.fill(T::NEG_INFINITY);
                } else {
                    row.iter_mut().for_each(|x| *x -= max);
                }
            }
            T::exp_slice(p);
            for (i, row) in p.chunks_exact(lk).enumerate() {
                inv[i] = if stats[2 * i] == T::NEG_INFINITY {
                    T::ZERO
                } else {
                    T::ONE / sum_slice(row)
                };
            }
        } else {
            for (i, row) in p.chunks_exact_mut(lk).enumerate() {
                let max = self.adjust_row(b, h, i, row, bias_done);
                stats[2 * i] = max;
                if max == T::NEG_INFINITY {
                    row.fill(T::ZERO);
                    inv[i] = T::ZERO;
                    continue;
                }
                // Unnormalised numerators and their sum in one pass; the 1/sum is applied to the
                // (narrower) output rows after the product instead of to every probability.
                inv[i] = T::ONE / T::exp_shift_sum(row, max);
            }
        }
    }

    /// `S = scale · Q Kᵀ` for pair `(b, h)` into `s` (`[Lq, Lk]`) on `path`.
    fn scores(&self, path: Path, b: usize, h: usize, sc_kt: &mut [T], s: &mut [T]) {
        let (qs, ks, _) = self.blocks(b, h);
        a_bt(path, qs, ks, self.scale, sc_kt, s);
    }
}

/// Forward of pair `(b, h)`: the output rows into `out` (`[Lq, dh]`, contiguous), the row
/// statistics into `stats` (`[Lq, 2]`) and, if `w` is not empty, the probabilities into `w`.
pub fn forward_pair<T: Float>(
    problem: &Problem<'_, T>,
    sc: &mut PairScratch<T>,
    pair: (usize, usize),
    out: &mut [T],
    stats: &mut [T],
    w: &mut [T],
) {
    let path = Path::of::<T>(problem.dims[3], problem.dims[4]);
    forward_pair_on(path, problem, sc, pair, out, stats, w);
}

/// [`forward_pair`] on `path` (the scratch made for it).
pub(super) fn forward_pair_on<T: Float>(
    path: Path,
    problem: &Problem<'_, T>,
    sc: &mut PairScratch<T>,
    (b, h): (usize, usize),
    out: &mut [T],
    stats: &mut [T],
    w: &mut [T],
) {
    let [_, _, lq, lk, dh] = problem.dims;
    #[cfg(target_arch = "x86_64")]
    if let Path::Avx2(cpu) = path {
        return super::pair_avx2::forward_pair(cpu, problem, sc, (b, h), out, stats, w);
    }
    let (_, _, vs) = problem.blocks(b, h);
    let p = &mut sc.block;
    let inv = &mut sc.row_scale;
    #[cfg(target_arch = "x86_64")]
    let fused = problem.fused_terms(path, (b, h));
    #[cfg(not(target_arch = "x86_64"))]
    let fused: Option<()> = None;
    if let Some(fused) = fused {
        #[cfg(target_arch = "x86_64")]
        {
            let (cpu, terms) = fused;
            let (q, kt) = problem.fused_operands(cpu, (b, h), &mut sc.kt);
            // SAFETY: the `Avx512Cpu` token exists only on a CPU with AVX-512F; the kernel
            // checks its slice bounds.
            unsafe {
                super::avx512::scores_softmax(q, kt, &terms, f32s_mut(p), f32s_mut(stats));
            }
        }
        for i in 0..lq {
            inv[i] = stats[2 * i + 1];
        }
    } else {
        problem.scores(path, b, h, &mut sc.kt, p);
        let bias_done = problem.add_bias_block(b, h, p);
        problem.numerators(b, h, bias_done, p, stats, inv);
    }
    for i in 0..lq {
        stats[2 * i + 1] = inv[i];
    }
    match path {
        #[cfg(target_arch = "x86_64")]
        Path::Avx512(cpu) => avx512_c_b(cpu, false, p, lq, vs, T::ONE, out),
        Path::Small => {
            let vp = small::padded_rows(vs, &mut sc.vp);
            small::c_b(p, lq, vp, dh, T::ONE, out);
        }
        _ => gemm(out, lq, dh, mat(p, lq, lk), vs.mat(), T::ONE),
    }
    for (o, &s) in out.chunks_exact_mut(dh).zip(inv.iter()) {
        o.iter_mut().for_each(|x| *x *= s);
    }
    if !w.is_empty() {
        for ((wr, pr), &s) in w
            .chunks_exact_mut(lk)
            .zip(p.chunks_exact(lk))
            .zip(inv.iter())
        {
            wr.iter_mut().zip(pr).for_each(|(w, &p)| *w = p * s);
        }
    }
}

/// The per-pair gradient outputs, each contiguous: `dq` `[Lq, dh]`, `dk` and `dv`
/// `[Lk, dh]`, and `ds` `[Lq, Lk]` (empty when the bias needs no gradient).
pub struct PairGrads<'g, T> {
    /// `∂L/∂Q` of the pair.
    pub dq: &'g mut [T],
    /// `∂L/∂K` of the pair.
    pub dk: &'g mut [T],
    /// `∂L/∂V` of the pair.
    pub dv: &'g mut [T],
    /// `∂L/∂S` (the bias gradient before broadcast reduction), or empty.
    pub ds: &'g mut [T],
}

/// How many elements of its scratch a pair's forward on this CPU's path leaves for backward
/// to read back instead of recomputing them ([`kept_exps`]): the AVX2 path's exponentials
/// (`Sᵀ`, bias, mask and `exp` are then not made twice); 0 on every other path.
pub fn kept_exps_len<T: Float>(dims: [usize; 5]) -> usize {
    let [_, _, lq, lk, dh] = dims;
    match Path::of::<T>(lk, dh) {
        #[cfg(target_arch = "x86_64")]
        Path::Avx2(_) => super::pair_avx2::saved_exps_len(lq, lk),
        _ => 0,
    }
}

/// The [`kept_exps_len`] elements that the latest [`forward_pair`] on `sc` left for backward.
pub fn kept_exps<T: Float>(sc: &PairScratch<T>, len: usize) -> &[T] {
    &sc.block[..len]
}

/// Backward of pair `(b, h)` from the output `out` and its gradient `go` (both laid out like
/// `q`), the forward's row statistics of the pair (`[Lq, 2]`) and what the forward kept of
/// its scratch ([`kept_exps`], or empty: then recomputed; the same bits either way).
///
/// # Panics
/// If `exps` is neither empty nor [`kept_exps_len`] long.
pub fn backward_pair<T: Float>(
    problem: &Problem<'_, T>,
    sc: &mut PairScratch<T>,
    pair: (usize, usize),
    saved: (&[T], &[T]),
    kept: (&[T], &[T]),
    grads: PairGrads<'_, T>,
) {
    let path = Path::of::<T>(problem.dims[3], problem.dims[4]);
    backward_pair_on(path, problem, sc, pair, saved, kept, grads);
}

/// [`backward_pair`] on `path` (the scratch made for it).
pub(super) fn backward_pair_on<T: Float>(
    path: Path,
    problem: &Problem<'_, T>,
    sc: &mut PairScratch<T>,
    (b, h): (usize, usize),
    (go, out): (&[T], &[T]),
    (stats, exps): (&[T], &[T]),
    grads: PairGrads<'_, T>,
) {
    let [_, _, lq, lk, dh] = problem.dims;
    #[cfg(target_arch = "x86_64")]
    if let Path::Avx2(cpu) = path {
        let saved = (go, out);
        return super::pair_avx2::backward_pair(
            cpu,
            problem,
            sc,
            (b, h),
            saved,
            stats,
            exps,
            grads,
        );
    }
    assert!(
        exps.is_empty(),
        "backward_pair: {} kept exponentials on the {path:?} path, which keeps none",
        exps.len()
    );
    let (qs, ks, vs) = problem.blocks(b, h);
    let dos = problem.like_q(go, b, h);
    let os = problem.like_q(out, b, h);
    let PairGrads { dq, dk, dv, ds } = grads;
    // dS is written straight into the bias gradient when there is one.
    let (p, dsb) = if ds.is_empty() {
        (&mut sc.block, &mut sc.block2[..])
    } else {
        (&mut sc.block, ds)
    };
    #[cfg(target_arch = "x86_64")]
    let fused = problem.fused_terms(path, (b, h));
    #[cfg(not(target_arch = "x86_64"))]
    let fused: Option<()> = None;
    if let Some(fused) = fused {
        #[cfg(target_arch = "x86_64")]
        {
            let (cpu, terms) = fused;
            let (q, kt) = problem.fused_operands(cpu, (b, h), &mut sc.kt);
            // SAFETY: the `Avx512Cpu` token exists only on a CPU with AVX-512F; the kernel
            // checks its slice bounds.
            unsafe {
                super::avx512::scores_probabilities(q, kt, &terms, f32s(stats), f32s_mut(p));
            }
        }
    } else {
        problem.scores(path, b, h, &mut sc.kt, p);
        let bias_done = problem.add_bias_block(b, h, p);
        for (i, row) in p.chunks_exact_mut(lk).enumerate() {
            let max = stats[2 * i];
            if max == T::NEG_INFINITY {
                row.fill(T::NEG_INFINITY);
                continue;
            }
            problem.adjust_row(b, h, i, row, bias_done);
            row.iter_mut().for_each(|x| *x -= max);
        }
        // P = exp(S − max) · inv over the whole block at once (fully masked rows give 0).
        T::exp_slice(p);
        for (i, row) in p.chunks_exact_mut(lk).enumerate() {
            let inv = stats[2 * i + 1];
            row.iter_mut().for_each(|x| *x *= inv);
        }
    }
    // dP = dO Vᵀ.
    a_bt(path, dos, vs, T::ONE, &mut sc.vt, dsb);
    for (i, (dsr, pr)) in dsb.chunks_exact_mut(lk).zip(p.chunks_exact(lk)).enumerate() {
        let d_i = dot(dos.row(i), os.row(i));
        dsr.iter_mut()
            .zip(pr)
            .for_each(|(x, &pj)| *x = pj * (*x - d_i));
    }
    #[cfg(target_arch = "x86_64")]
    if let Path::Avx512(cpu) = path {
        avx512_c_b(cpu, true, p, lk, dos, T::ONE, dv);
        avx512_c_b(cpu, false, dsb, lq, ks, problem.scale, dq);
        avx512_c_b(cpu, true, dsb, lk, qs, problem.scale, dk);
        return;
    }
    if path == Path::Small {
        // dV = Pᵀ dO, dQ = scale·dS K, dK = scale·dSᵀ Q on the small path.
        small::transpose(p, lq, lk, &mut sc.pt);
        small::transpose(dsb, lq, lk, &mut sc.dst);
        let dop = small::padded_rows(dos, &mut sc.dop);
        small::c_b(&sc.pt, lk, dop, dh, T::ONE, dv);
        let kp = small::padded_rows(ks, &mut sc.kp);
        small::c_b(dsb, lq, kp, dh, problem.scale, dq);
        let qp = small::padded_rows(qs, &mut sc.qp);
        small::c_b(&sc.dst, lk, qp, dh, problem.scale, dk);
    } else {
        gemm(dv, lk, dh, mat(p, lq, lk).transpose(), dos.mat(), T::ONE);
        gemm(dq, lq, dh, mat(dsb, lq, lk), ks.mat(), problem.scale);
        gemm(
            dk,
            lk,
            dh,
            mat(dsb, lq, lk).transpose(),
            qs.mat(),
            problem.scale,
        );
    }
}
