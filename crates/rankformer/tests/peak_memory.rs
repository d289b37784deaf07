//! The peak resident memory of a phase (`rankformer::peak_memory`), in a test binary of its
//! own: the peak is the whole process's, so no other test may allocate beside it.

use rankformer::peak_memory::{peak_of, peak_rss_mib, reset_peak};

/// A phase that holds 64 MiB more than the process did peaks at least that much above
/// the process's resident memory after the reset; the next phase, reset again, does not
/// carry that peak.
#[test]
fn a_phase_peak_counts_its_own_allocation_and_resets() {
    if !reset_peak() {
        eprintln!("skipped: this system cannot reset the peak resident memory");
        return;
    }
    let before = peak_rss_mib().expect("VmHWM after a reset");
    let (sum, big) = peak_of(|| {
        let v = vec![1u8; 64 << 20];
        v.iter().map(|&x| x as u64).sum::<u64>()
    });
    assert_eq!(sum, 64 << 20);
    let big = big.expect("a peak");
    assert!(big >= before + 60.0, "peak {big} MiB, before {before} MiB");
    let ((), small) = peak_of(|| ());
    let small = small.expect("a peak");
    assert!(
        small < big - 40.0,
        "after the reset {small} MiB, the big phase {big} MiB"
    );
}
