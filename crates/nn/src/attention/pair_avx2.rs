//! The fused kernel's work on one (batch, head) pair on the AVX2 path
//! ([`super::avx2`]: f32, `d_head = 16`, at most 256 keys): the same function as
//! [`super::pair`]'s generic code, in the same order of operations (so the same bits), with
//! the score blocks kept transposed (queries along the lanes) in the thread's scratch, sixteen
//! queries a block.
//!
//! Forward per block: `Sᵀ = scale·K Qᵀ`, the bias and mask, the lane-wise maximum, `exp` and
//! `1/Σ`; then `O = P V` over all blocks, each row scaled by its `1/Σ`. Backward per block:
//! `Pᵀ` from the forward's exponentials when they were kept ([`saved_exps_len`]), else
//! recomputed from the saved maximum and `1/Σ` (the same bits either way), then
//! `dPᵀ = V dOᵀ`, `dSᵀ = Pᵀ ⊙ (dPᵀ − d)` with `d_i = dO_i · O_i`; then `dV = Pᵀ dO`,
//! `dQ = scale·dS K`, `dK = scale·dSᵀ Q`.

use autograd::Float;

use super::avx2::{self, BLOCK, Transposed};
use super::pair::{PairGrads, PairScratch, Problem, SHORT_ROW, dot};
use super::path::{Avx2Cpu, f32s, f32s_mut};

/// `x` as an `f32` (this path runs only for `T = f32`; checked).
#[inline]
fn as_f32<T: Float>(x: T) -> f32 {
    f32s(std::slice::from_ref(&x))[0]
}

/// Adds pair `(b, h)`'s bias to the transposed scores `st` of queries `i0..i0 + nq` and sets
/// its excluded keys to `-inf` (the generic code's `s + b`, then the mask).
fn terms_t<T: Float>(
    problem: &Problem<'_, T>,
    (b, h): (usize, usize),
    i0: usize,
    nq: usize,
    st: &mut [T],
) {
    let lk = problem.dims[3];
    if let Some((bias, at)) = problem.bias {
        let step = at.col();
        if step == 1 {
            // Rows of keys side by side (the model's full `b_ij` and `c_kl`): transposed in
            // registers, eight by eight.
            let bases: [usize; BLOCK] = std::array::from_fn(|l| at.row(b, h, i0 + l.min(nq - 1)));
            // SAFETY: the path exists only on a CPU with AVX2 and FMA (the caller holds the
            // `Avx2Cpu` token); the kernel checks its slice bounds.
            unsafe { avx2::add_rows_t(f32s(bias), &bases, nq, lk, f32s_mut(st)) };
        } else {
            for l in 0..nq {
                let base = at.row(b, h, i0 + l);
                for j in 0..lk {
                    st[j * BLOCK + l] += bias[base + j * step];
                }
            }
        }
    }
    if let Some((mask, at)) = problem.mask {
        let step = at.col();
        if at.rows_repeat() {
            // A key-padding mask: whole key rows.
            let base = at.row(b, h, 0);
            for j in (0..lk).filter(|&j| mask[base + j * step]) {
                st[j * BLOCK..][..nq].fill(T::NEG_INFINITY);
            }
            return;
        }
        for l in 0..nq {
            let base = at.row(b, h, i0 + l);
            for j in 0..lk {
                if mask[base + j * step] {
                    st[j * BLOCK + l] = T::NEG_INFINITY;
                }
            }
        }
    }
}

/// The scratch's `[16, 16]` buffer for `Qᵀ` and `dOᵀ` (made by [`PairScratch`] for this
/// path).
fn lanes_scratch<T: Float>(buf: &mut [T]) -> &mut [f32; avx2::WIDTH * BLOCK] {
    (&mut f32s_mut(buf)[..avx2::WIDTH * BLOCK])
        .try_into()
        .expect("PairScratch holds a [16, 16] block for the AVX2 path")
}

/// The query blocks of `lq` queries: `(block, first query, queries)`.
fn query_blocks(lq: usize) -> impl Iterator<Item = (usize, usize, usize)> {
    (0..lq)
        .step_by(BLOCK)
        .enumerate()
        .map(move |(blk, i0)| (blk, i0, (lq - i0).min(BLOCK)))
}

/// How many elements of a pair's forward [`forward_pair`] leaves in the scratch's `block`
/// as its exponentials `exp(S − max)`, transposed block by block (sixteen queries a block,
/// padding lanes included): what [`backward_pair`] reads instead of recomputing `S`, the
/// bias, the mask and `exp`.
pub fn saved_exps_len(lq: usize, lk: usize) -> usize {
    lq.div_ceil(BLOCK) * lk * BLOCK
}

/// Forward of pair `(b, h)` on the AVX2 path (`_cpu` proves the CPU has it): as
/// [`super::pair::forward_pair`].
pub fn forward_pair<T: Float>(
    _cpu: Avx2Cpu,
    problem: &Problem<'_, T>,
    sc: &mut PairScratch<T>,
    (b, h): (usize, usize),
    out: &mut [T],
    stats: &mut [T],
    w: &mut [T],
) {
    let [_, _, lq, lk, _] = problem.dims;
    let (qs, ks, vs) = problem.blocks(b, h);
    let scale = as_f32(problem.scale);
    let span = lk * BLOCK;
    for (blk, i0, nq) in query_blocks(lq) {
        let sb = &mut sc.block[blk * span..][..span];
        let q = f32s(&qs.raw()[i0 * qs.stride..]);
        let qt = lanes_scratch(&mut sc.kt);
        // SAFETY: the `Avx2Cpu` token exists only on a CPU with AVX2 and FMA; the kernels
        // check their slice bounds themselves.
        unsafe {
            let (k, ks_) = (f32s(ks.raw()), ks.stride);
            avx2::scores_t(q, nq, qs.stride, k, lk, ks_, scale, qt, f32s_mut(sb))
        };
        terms_t(problem, (b, h), i0, nq, sb);
        let (mut max, mut inv) = ([0.0f32; BLOCK], [0.0f32; BLOCK]);
        // SAFETY: as above.
        unsafe {
            avx2::shift_t(f32s_mut(sb), lk, nq, &mut max, true);
            avx2::sums_t(f32s(sb), lk, nq, lk >= SHORT_ROW, &max, &mut inv);
        }
        let (stats, row_scale) = (f32s_mut(stats), f32s_mut(&mut sc.row_scale));
        for l in 0..nq {
            stats[2 * (i0 + l)] = max[l];
            stats[2 * (i0 + l) + 1] = inv[l];
            row_scale[i0 + l] = inv[l];
        }
    }
    let p = Transposed {
        data: f32s(&sc.block[..lq.div_ceil(BLOCK) * span]),
        nq: lq,
        nk: lk,
    };
    let row_scale = f32s(&sc.row_scale[..lq]);
    // SAFETY: as above.
    unsafe {
        avx2::c_rows(
            p,
            f32s(vs.raw()),
            vs.stride,
            1.0,
            Some(row_scale),
            f32s_mut(out),
        )
    };
    if !w.is_empty() {
        let w = f32s_mut(w);
        for i in 0..lq {
            for j in 0..lk {
                w[i * lk + j] = p.data[p.at(i, j)] * row_scale[i];
            }
        }
    }
}

/// Backward of pair `(b, h)` on the AVX2 path (`_cpu` proves the CPU has it): as
/// [`super::pair::backward_pair`]. `exps` is the pair's [`saved_exps_len`] exponentials as
/// its forward left them in the scratch, or empty to recompute them.
///
/// # Panics
/// If `exps` is neither empty nor [`saved_exps_len`] long.
#[allow(clippy::too_many_arguments)]
pub fn backward_pair<T: Float>(
    _cpu: Avx2Cpu,
    problem: &Problem<'_, T>,
    sc: &mut PairScratch<T>,
    (b, h): (usize, usize),
    (go, out): (&[T], &[T]),
    stats: &[T],
    exps: &[T],
    grads: PairGrads<'_, T>,
) {
    let [_, _, lq, lk, _] = problem.dims;
    let (qs, ks, vs) = problem.blocks(b, h);
    let (dos, os) = (problem.like_q(go, b, h), problem.like_q(out, b, h));
    let scale = as_f32(problem.scale);
    let span = lk * BLOCK;
    let n = saved_exps_len(lq, lk);
    assert!(
        exps.is_empty() || exps.len() == n,
        "pair_avx2::backward_pair: {} saved exponentials for Lq {lq}, Lk {lk} (want {n})",
        exps.len()
    );
    let (pt, dst) = (&mut sc.block[..n], &mut sc.block2[..n]);
    if !exps.is_empty() {
        pt.copy_from_slice(exps);
    }
    let stats = f32s(stats);
    for (blk, i0, nq) in query_blocks(lq) {
        let pb = &mut pt[blk * span..][..span];
        let db = &mut dst[blk * span..][..span];
        let d_o = f32s(&dos.raw()[i0 * dos.stride..]);
        let (mut max, mut inv, mut d) = ([0.0f32; BLOCK], [0.0f32; BLOCK], [0.0f32; BLOCK]);
        for l in 0..nq {
            max[l] = stats[2 * (i0 + l)];
            inv[l] = stats[2 * (i0 + l) + 1];
            d[l] = as_f32(dot(dos.row(i0 + l), os.row(i0 + l)));
        }
        if exps.is_empty() {
            let q = f32s(&qs.raw()[i0 * qs.stride..]);
            let qt = lanes_scratch(&mut sc.kt);
            // SAFETY: the `Avx2Cpu` token exists only on a CPU with AVX2 and FMA; the
            // kernels check their slice bounds themselves.
            unsafe {
                let (k, ks_) = (f32s(ks.raw()), ks.stride);
                avx2::scores_t(q, nq, qs.stride, k, lk, ks_, scale, qt, f32s_mut(pb))
            };
            terms_t(problem, (b, h), i0, nq, pb);
            // SAFETY: as above.
            unsafe { avx2::shift_t(f32s_mut(pb), lk, nq, &mut max, false) };
        }
        // SAFETY: as above.
        unsafe {
            avx2::scale_t(f32s_mut(pb), lk, nq, &inv);
            let (v, vs_) = (f32s(vs.raw()), vs.stride);
            let qt = lanes_scratch(&mut sc.kt);
            avx2::scores_t(d_o, nq, dos.stride, v, lk, vs_, 1.0, qt, f32s_mut(db));
            avx2::grad_scores_t(f32s(pb), f32s_mut(db), lk, nq, &d);
        }
    }
    let p = Transposed {
        data: f32s(pt),
        nq: lq,
        nk: lk,
    };
    let ds_t = Transposed {
        data: f32s(dst),
        nq: lq,
        nk: lk,
    };
    let PairGrads { dq, dk, dv, ds } = grads;
    // SAFETY: as above.
    unsafe {
        avx2::ct_rows(p, f32s(dos.raw()), dos.stride, 1.0, f32s_mut(dv));
        avx2::c_rows(ds_t, f32s(ks.raw()), ks.stride, scale, None, f32s_mut(dq));
        avx2::ct_rows(ds_t, f32s(qs.raw()), qs.stride, scale, f32s_mut(dk));
    }
    if !ds.is_empty() {
        let ds = f32s_mut(ds);
        for (blk, i0, nq) in query_blocks(lq) {
            // SAFETY: as above.
            unsafe { avx2::store_rows(&ds_t.data[blk * span..], nq, lk, &mut ds[i0 * lk..]) };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::pair::{Broadcast, Place, backward_pair_on, forward_pair_on};
    use super::super::path::Path;
    use super::*;

    fn values(len: usize, seed: usize) -> Vec<f32> {
        (0..len)
            .map(|i| (((i + seed) * 7919) % 211) as f32 / 50.0 - 2.1)
            .collect()
    }

    fn bits(x: &[f32]) -> Vec<u32> {
        x.iter().map(|v| v.to_bits()).collect()
    }

    /// One pair's forward and backward results on `path`; with `keep`, backward reads the
    /// exponentials that the forward kept (the AVX2 path) instead of recomputing them.
    #[allow(clippy::type_complexity)]
    fn run(
        path: Path,
        problem: &Problem<'_, f32>,
        (b, h): (usize, usize),
        (go, out): (&[f32], &[f32]),
        keep: bool,
    ) -> [Vec<u32>; 7] {
        let [_, _, lq, lk, dh] = problem.dims;
        let mut sc = PairScratch::for_path(problem.dims, path);
        let (mut o, mut stats, mut w) = (vec![0.0; lq * dh], vec![0.0; 2 * lq], vec![0.0; lq * lk]);
        forward_pair_on(path, problem, &mut sc, (b, h), &mut o, &mut stats, &mut w);
        let exps = if keep {
            sc.block[..saved_exps_len(lq, lk)].to_vec()
        } else {
            vec![]
        };
        // Whatever else the scratch holds must not matter to a backward that kept them.
        if keep {
            sc.block.fill(f32::NAN);
        }
        let (mut dq, mut dk, mut dv) = (vec![0.0; lq * dh], vec![0.0; lk * dh], vec![0.0; lk * dh]);
        let mut ds = vec![0.0; if problem.bias.is_some() { lq * lk } else { 0 }];
        let grads = PairGrads {
            dq: &mut dq,
            dk: &mut dk,
            dv: &mut dv,
            ds: &mut ds,
        };
        backward_pair_on(
            path,
            problem,
            &mut sc,
            (b, h),
            (go, out),
            (&stats, &exps),
            grads,
        );
        [o, stats, w, dq, dk, dv, ds].map(|x| bits(&x))
    }

    #[test]
    fn the_avx2_path_gives_the_generic_bits() {
        let Some(cpu) = Avx2Cpu::detect() else {
            eprintln!("skipped: no AVX2 and FMA on this CPU (or RANKFORMER_KERNELS=generic)");
            return;
        };
        // (Lq, Lk, full bias, mask: 0 none, 1 key padding, 2 full with an all-masked row).
        for (lq, lk, with_bias, mask_kind) in [
            (8, 8, false, 0),
            (12, 12, false, 1),
            (6, 6, true, 1),
            (20, 16, true, 2),
            (1, 3, false, 0),
            (33, 7, true, 2),
            (9, 15, false, 2),
            (20, 20, true, 1),
            (33, 40, true, 1),
            (64, 64, true, 1),
            (17, 64, false, 2),
            (5, 31, true, 0),
            // Beyond 64 keys: faer on the generic path, whose sums these kernels follow.
            (70, 65, true, 1),
            (20, 100, false, 2),
            (256, 256, false, 0),
            (33, 256, true, 1),
            (16, 129, true, 2),
        ] {
            let (batch, heads, dh) = (2, 3, 16);
            let width = heads * dh;
            let q = values(batch * lq * width, lq);
            let kv = values(batch * lk * 2 * width, lk + 1);
            let full = [batch, heads, lq, lk];
            let bias = values(batch * heads * lq * lk, 7);
            let mask_shape = if mask_kind == 1 {
                vec![batch, 1, 1, lk]
            } else {
                full.to_vec()
            };
            let n: usize = mask_shape.iter().product();
            // Every third key excluded; in the full mask query 0 of every pair loses them all.
            let mask: Vec<bool> = (0..n)
                .map(|e| e % 3 == 1 || (mask_kind == 2 && (e / lk) % lq == 0))
                .collect();
            let bias_at = Broadcast::new(&full, &full);
            let mask_at = Broadcast::new(&mask_shape, &full);
            let problem = Problem {
                q: &q,
                k: &kv,
                v: &kv,
                q_at: Place::packed(0, lq, width, dh),
                k_at: Place::packed(0, lk, 2 * width, dh),
                v_at: Place::packed(width, lk, 2 * width, dh),
                bias: with_bias.then_some((&bias[..], &bias_at)),
                mask: (mask_kind > 0).then_some((&mask[..], &mask_at)),
                dims: [batch, heads, lq, lk, dh],
                scale: 0.25,
            };
            // Any output and gradient laid out like `q` will do for comparing the paths.
            let (go, out) = (values(q.len(), 3), values(q.len(), 5));
            // The generic path: the small loops up to 16 keys, faer beyond.
            let generic_path = if lk <= 16 { Path::Small } else { Path::Faer };
            for pair in [(0, 0), (1, 2)] {
                let generic = run(generic_path, &problem, pair, (&go, &out), false);
                for keep in [false, true] {
                    let avx2 = run(Path::Avx2(cpu), &problem, pair, (&go, &out), keep);
                    for (name, (g, a)) in ["out", "stats", "weights", "dq", "dk", "dv", "dbias"]
                        .iter()
                        .zip(generic.iter().zip(&avx2))
                    {
                        assert_eq!(
                            g, a,
                            "{name} of pair {pair:?}, Lq {lq}, Lk {lk}, keep {keep}"
                        );
                    }
                }
            }
        }
    }
}
