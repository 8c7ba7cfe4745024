//! The CLI's malloc settings.
//!
//! A check allocates and frees buffers of several to tens of megabytes, one stage
//! after another. glibc serves blocks above its mmap threshold with fresh `mmap`s
//! and unmaps them on free, so every stage faults in and zeroes new pages, and on a
//! VM whose balloon has handed free memory back to the host each first touch costs
//! several microseconds (measured here: 6.6 µs per 4 KiB page, against 0.9 µs for a
//! page the guest still holds). Keeping freed blocks in the heap for reuse cut a
//! 1.3M-face `meshflow check` from 72.7k to 49.5k page faults and its system time
//! from 214 to 136 ms. The process is short-lived, so holding its peak until exit
//! costs nothing.

/// Keep freed memory in the heap instead of returning it to the kernel.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // glibc's largest allowed mmap threshold (HEAP_MAX_SIZE / 2 on 64-bit):
        // blocks up to 32 MiB come from the heap and go back to it.
        const MMAP_THRESHOLD: libc::c_int = 32 << 20;
        // SAFETY: mallopt only changes allocator parameters; it is called before
        // any other thread exists.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
            libc::mallopt(libc::M_TRIM_THRESHOLD, libc::c_int::MAX);
        }
    }
}
