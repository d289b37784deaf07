//! This process's peak resident memory (`VmHWM` of `/proc/self/status`), and a reset of it
//! (`/proc/self/clear_refs`, value `5`), so that a benchmark can state what each of its
//! phases needs rather than the largest of them. Linux only: elsewhere both say `None` /
//! `false`.

/// This process's peak resident memory since start or the last [`reset_peak`], MiB.
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Sets the peak to the present resident memory; whether the kernel took it.
pub fn reset_peak() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// The peak resident memory of running `f`, MiB (including what the process held before),
/// with `f`'s result; `None` where the peak cannot be reset.
pub fn peak_of<R>(f: impl FnOnce() -> R) -> (R, Option<f64>) {
    let reset = reset_peak();
    let r = f();
    (r, if reset { peak_rss_mib() } else { None })
}
