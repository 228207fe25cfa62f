//! Giving freed memory back to the operating system.
//!
//! glibc keeps the pages of freed allocations in its per-thread arenas, so after a burst of
//! sessions closes the server's RSS would stay at its peak. The reaper calls
//! [`release_free_memory`] about once a second after sessions were closed, and RSS falls back
//! (before, peak and after: BENCHMARKS.md, "Load").

/// Returns the free pages of every malloc arena to the OS (glibc's `malloc_trim`); a no-op on
/// other allocators.
pub fn release_free_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: `malloc_trim` takes no pointers and only releases memory that is already free;
    // glibc documents it as safe to call at any time from any thread.
    #[allow(unsafe_code)]
    unsafe {
        libc::malloc_trim(0);
    }
}
