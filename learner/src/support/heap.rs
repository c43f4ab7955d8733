//! The process heap, tuned for libtorch's CPU tensors.
//!
//! A training step allocates and frees the same few hundred tensors every
//! time, many of them 64 KB–1 MB. glibc hands blocks above its mmap
//! threshold straight to the kernel (`mmap`/`munmap`) and trims the heap top
//! after each large free, so every step page-faults fresh, zeroed pages back
//! in: 13 % of an IBRL update's time was the kernel's (`perf record` on
//! `rl bench-update`, E = 2, 1 thread, 2026-12-18). Keeping those blocks in
//! the heap makes the update ≈ 13 % faster (learner/RL_BENCHMARKS.md). The
//! cost is that freed memory stays mapped: the resident size stays at the
//! step's peak (tens of MB for the RL nets).

/// Blocks up to this size come from the heap (glibc's maximum, 32 MB).
const MMAP_THRESHOLD: i32 = 32 << 20;
/// The heap top is returned to the kernel only beyond this much free.
const TRIM_THRESHOLD: i32 = 512 << 20;
/// Extra grown at each heap extension.
const TOP_PAD: i32 = 64 << 20;

/// Sets the thresholds above (call once, first thing in `main`). Returns
/// the settings glibc refused (none on glibc; every one on other libcs,
/// where this is a no-op).
pub fn tune_for_tensors() -> Vec<&'static str> {
    let mut refused = Vec::new();
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    for (name, param, value) in [
        ("M_MMAP_THRESHOLD", libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD),
        ("M_TRIM_THRESHOLD", libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD),
        ("M_TOP_PAD", libc::M_TOP_PAD, TOP_PAD),
    ] {
        // SAFETY: mallopt only changes allocator parameters; called before
        // any other thread exists.
        if unsafe { libc::mallopt(param, value) } != 1 {
            refused.push(name);
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    refused.extend(["M_MMAP_THRESHOLD", "M_TRIM_THRESHOLD", "M_TOP_PAD"]);
    refused
}
