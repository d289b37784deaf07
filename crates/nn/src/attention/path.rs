//! Which code computes a pair's products ([`Path`]), and the products' dispatch: the
//! AVX-512 kernels of [`super::avx512`] (f32, head width 16, at most 64 keys, a CPU that has
//! AVX-512F), the AVX2 + FMA whole-pair kernels of [`super::avx2`] (f32, head width 16, at
//! most 256 keys), [`super::small`]'s generic register-blocked loops (at most 16 keys), or
//! faer GEMMs.

use autograd::Float;
use faer::linalg::matmul::matmul as faer_matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::rows::Rows;
use super::small;

/// Proof that this CPU has AVX-512F: the field is private, so only [`Avx512Cpu::detect`]
/// (which asks CPUID) can make one, and a safe function that holds one may call the
/// `#[target_feature(enable = "avx512f")]` kernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Avx512Cpu(());

impl Avx512Cpu {
    /// The token, if this CPU has AVX-512F and [`KERNELS_ENV`] asks for the fastest path
    /// (two atomic loads after the first call).
    #[inline]
    pub fn detect() -> Option<Self> {
        #[cfg(target_arch = "x86_64")]
        if super::avx512::available() && kernel_choice() == KernelChoice::Auto {
            return Some(Self(()));
        }
        None
    }
}

/// Proof that this CPU has AVX2 and FMA (as [`Avx512Cpu`]): only [`Avx2Cpu::detect`] makes
/// one, and a function that holds one may call the `#[target_feature(enable = "avx2,fma")]`
/// kernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Avx2Cpu(());

impl Avx2Cpu {
    /// The token, if this CPU has AVX2 and FMA and [`KERNELS_ENV`] does not ask for the
    /// generic kernels.
    #[inline]
    pub fn detect() -> Option<Self> {
        #[cfg(target_arch = "x86_64")]
        if super::avx2::available() && kernel_choice() != KernelChoice::Generic {
            return Some(Self(()));
        }
        None
    }
}

/// The environment variable that chooses the attention kernels: `generic` runs the portable
/// paths (register-blocked loops and faer) even where the CPU has AVX2 or AVX-512, `avx2`
/// the AVX2 kernels even where it has AVX-512 (what an AVX2-only CPU runs), so that every
/// path can be measured and tested on one machine; unset or `auto`, the fastest path the CPU
/// has. Read once per process.
pub const KERNELS_ENV: &str = "RANKFORMER_KERNELS";

/// What [`KERNELS_ENV`] asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelChoice {
    /// The fastest path this CPU has (unset, empty or `auto`).
    Auto,
    /// The portable loops and faer (`generic`).
    Generic,
    /// The AVX2 kernels where the CPU has AVX2, never the AVX-512 ones (`avx2`).
    Avx2,
}

/// What [`KERNELS_ENV`] asks for.
///
/// # Errors
/// A message naming the variable when it holds anything else (a misspelt setting would
/// otherwise measure the wrong kernels without a word). Programs check it at start.
pub fn kernel_setting() -> Result<KernelChoice, String> {
    match std::env::var(KERNELS_ENV) {
        Err(std::env::VarError::NotPresent) => Ok(KernelChoice::Auto),
        Ok(v) if v.is_empty() || v == "auto" => Ok(KernelChoice::Auto),
        Ok(v) if v == "generic" => Ok(KernelChoice::Generic),
        Ok(v) if v == "avx2" => Ok(KernelChoice::Avx2),
        Ok(v) => Err(format!(
            "{KERNELS_ENV}={v:?}: expected `auto`, `generic` or `avx2`"
        )),
        Err(e) => Err(format!("{KERNELS_ENV}: {e}")),
    }
}

/// [`kernel_setting`], read once per process. An invalid setting counts as `auto` here, so
/// that no kernel call can fail on it; the `rankformer` binary refuses it with
/// [`kernel_setting`]'s error before any work, and a program that embeds the library can do
/// the same.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
fn kernel_choice() -> KernelChoice {
    static CHOICE: std::sync::OnceLock<KernelChoice> = std::sync::OnceLock::new();
    *CHOICE.get_or_init(|| kernel_setting().unwrap_or(KernelChoice::Auto))
}

/// What the attention kernels run on this machine, in words (`bench attention` and
/// `bench train` print it): the AVX-512 path, the AVX2 one, or the generic one, and why.
pub fn kernel_description() -> String {
    #[cfg(target_arch = "x86_64")]
    {
        use super::{avx2, avx512};
        let avx2_path = || {
            format!(
                "avx2 (f32, head width {}, up to {} keys; generic loops and faer beyond)",
                avx2::WIDTH,
                avx2::MAX_KEYS
            )
        };
        match (kernel_choice(), avx512::available(), avx2::available()) {
            (KernelChoice::Auto, true, avx2_too) => {
                let short = if avx2_too {
                    format!("; up to {AVX2_KEYS_ON_AVX512} keys on the avx2 kernels")
                } else {
                    String::new()
                };
                return format!(
                    "avx512 (f32, head width {}, up to {} keys{short}; generic loops and faer beyond)",
                    avx512::WIDTH,
                    avx512::MAX_KEYS
                );
            }
            (KernelChoice::Generic, true, _) => {
                return format!("generic ({KERNELS_ENV}=generic; this CPU has AVX-512F)");
            }
            (KernelChoice::Generic, false, true) => {
                return format!("generic ({KERNELS_ENV}=generic; this CPU has AVX2 and FMA)");
            }
            (_, true, true) => {
                return format!(
                    "{} ({KERNELS_ENV}=avx2; this CPU has AVX-512F)",
                    avx2_path()
                );
            }
            (_, false, true) => return format!("{} (this CPU has no AVX-512F)", avx2_path()),
            _ => {}
        }
    }
    "generic (this CPU has neither AVX-512F nor AVX2 with FMA)".to_string()
}

/// On a CPU with AVX-512F, pairs of at most this many keys run on the AVX2 kernels
/// ([`Path::of`]).
pub const AVX2_KEYS_ON_AVX512: usize = 8;

/// Which code computes a pair's products.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Path {
    /// [`super::avx512`]: f32, `d_head = 16`, at most 64 keys, on a CPU with AVX-512F (the
    /// token proves it).
    Avx512(Avx512Cpu),
    /// [`super::avx2`]: f32, `d_head = 16`, at most 256 keys (64 on a CPU that also has
    /// AVX-512F), on a CPU with AVX2 and FMA (the token proves it); the whole pair, forward
    /// and backward.
    Avx2(Avx2Cpu),
    /// [`small`]: at most `small::LANES` keys.
    Small,
    /// faer GEMMs.
    Faer,
}

impl Path {
    /// The path for pairs of `lk` keys and `dh`-wide heads in `T`.
    #[inline]
    pub fn of<T: Float>(lk: usize, dh: usize) -> Self {
        #[cfg(target_arch = "x86_64")]
        if is_f32::<T>()
            && dh == super::avx512::WIDTH
            && lk <= super::avx512::MAX_KEYS
            && let Some(cpu) = Avx512Cpu::detect()
        {
            // The AVX-512 kernels lay the keys along a vector's sixteen lanes, so a pair of
            // at most eight keys leaves half of every score vector empty; the AVX2 kernels
            // lay the queries along the lanes and waste none (the same bits either way).
            // Measured on a Zen 4 EPYC, `bench attention`'s temporal shape (8 keys):
            // forward 364–389 µs against 492–614, forward+backward 1192–1780 against
            // 1446–2257 (docs/benchmarks.md).
            if lk <= AVX2_KEYS_ON_AVX512
                && let Some(avx2) = Avx2Cpu::detect()
            {
                return Path::Avx2(avx2);
            }
            return Path::Avx512(cpu);
        }
        #[cfg(target_arch = "x86_64")]
        if is_f32::<T>()
            && dh == super::avx2::WIDTH
            && lk <= super::avx2::MAX_KEYS
            && (lk <= super::avx2::MAX_KEYS_BESIDE_AVX512 || Avx512Cpu::detect().is_none())
            && let Some(cpu) = Avx2Cpu::detect()
        {
            return Path::Avx2(cpu);
        }
        if lk <= small::LANES {
            Path::Small
        } else {
            Path::Faer
        }
    }
}

/// Whether `T` is `f32`.
#[inline]
pub fn is_f32<T: Float>() -> bool {
    std::any::TypeId::of::<T>() == std::any::TypeId::of::<f32>()
}

/// `x` as `f32`s (for the AVX-512 kernels; checked, so any caller is sound).
#[cfg(target_arch = "x86_64")]
#[inline]
pub fn f32s<T: Float>(x: &[T]) -> &[f32] {
    assert!(is_f32::<T>(), "f32s: element type is not f32");
    // SAFETY: T is f32 (checked), so the slice is a slice of f32.
    unsafe { &*(x as *const [T] as *const [f32]) }
}

/// `x` as mutable `f32`s (as [`f32s`]).
#[cfg(target_arch = "x86_64")]
#[inline]
pub fn f32s_mut<T: Float>(x: &mut [T]) -> &mut [f32] {
    assert!(is_f32::<T>(), "f32s_mut: element type is not f32");
    // SAFETY: T is f32 (checked), so the slice is a slice of f32.
    unsafe { &mut *(x as *mut [T] as *mut [f32]) }
}

/// `dst (rows × cols, contiguous) = alpha · lhs · rhs` on one thread.
#[inline]
pub fn gemm<T: Float>(
    dst: &mut [T],
    rows: usize,
    cols: usize,
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
    alpha: T,
) {
    let dst = MatMut::from_row_major_slice_mut(dst, rows, cols);
    faer_matmul(dst, Accum::Replace, lhs, rhs, alpha, Par::Seq);
}

/// `out = alpha · a bᵀ` (`[a.rows, b.rows]`, contiguous) on `path`; `bt` is the scratch
/// for `b` transposed (the small paths').
#[inline]
pub fn a_bt<T: Float>(
    path: Path,
    a: Rows<'_, T>,
    b: Rows<'_, T>,
    alpha: T,
    bt: &mut [T],
    out: &mut [T],
) {
    match path {
        #[cfg(target_arch = "x86_64")]
        Path::Avx512(_cpu) => {
            let (bt, out) = (f32s_mut(bt), f32s_mut(out));
            let alpha = f32s(std::slice::from_ref(&alpha))[0];
            // SAFETY: the `Avx512Cpu` token exists only on a CPU with AVX-512F; the kernels
            // check their slice bounds themselves.
            unsafe {
                super::avx512::transpose_panels(f32s(b.raw()), b.rows, b.stride, bt);
                super::avx512::a_bt(f32s(a.raw()), a.rows, a.stride, bt, b.rows, alpha, out);
            }
        }
        Path::Small => {
            small::transpose_padded(b, bt);
            small::a_bt(a, bt, b.rows, alpha, out);
        }
        _ => gemm(out, a.rows, b.rows, a.mat(), b.mat().transpose(), alpha),
    }
}

/// `out = alpha · coef b` (`coef` `[rows, b.rows]`), or `alpha · coefᵀ b` if `transposed`
/// (`coef` `[b.rows, rows]`), on the AVX-512 path (`_cpu` proves the CPU has it); `out` is
/// `[rows, 16]`, contiguous.
#[cfg(target_arch = "x86_64")]
#[inline]
pub fn avx512_c_b<T: Float>(
    _cpu: Avx512Cpu,
    transposed: bool,
    coef: &[T],
    rows: usize,
    b: Rows<'_, T>,
    alpha: T,
    out: &mut [T],
) {
    let (coef, out) = (f32s(coef), f32s_mut(out));
    let alpha = f32s(std::slice::from_ref(&alpha))[0];
    let b = (f32s(b.raw()), b.rows, b.stride);
    // SAFETY: the `Avx512Cpu` token exists only on a CPU with AVX-512F; the kernels check
    // their slice bounds themselves.
    unsafe {
        if transposed {
            super::avx512::ct_b(coef, rows, b, alpha, out);
        } else {
            super::avx512::c_b(coef, rows, b, alpha, out);
        }
    }
}

/// A contiguous row-major block as a faer view.
#[inline]
pub fn mat<T: Float>(data: &[T], rows: usize, cols: usize) -> MatRef<'_, T> {
    MatRef::from_row_major_slice(data, rows, cols)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_pairs_take_the_avx2_kernels_on_an_avx512_cpu() {
        let (Some(_), Some(_)) = (Avx512Cpu::detect(), Avx2Cpu::detect()) else {
            eprintln!("skipped: this CPU (or RANKFORMER_KERNELS) runs no AVX-512 kernel");
            return;
        };
        for lk in 1..=AVX2_KEYS_ON_AVX512 {
            assert!(
                matches!(Path::of::<f32>(lk, 16), Path::Avx2(_)),
                "{lk} keys"
            );
        }
        for lk in [AVX2_KEYS_ON_AVX512 + 1, 16, 54, 64] {
            assert!(
                matches!(Path::of::<f32>(lk, 16), Path::Avx512(_)),
                "{lk} keys"
            );
        }
        assert_eq!(Path::of::<f32>(65, 16), Path::Faer);
        assert_eq!(Path::of::<f64>(8, 16), Path::Small);
        assert_eq!(Path::of::<f32>(8, 32), Path::Small);
    }
}
