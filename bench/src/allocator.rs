//! The allocator of the harness's binaries: mimalloc, told to keep freed memory.
//!
//! Training allocates and frees activations of tens of megabytes every step. glibc returns
//! such blocks to the kernel at once and mimalloc, by default, after 10 ms; either way the
//! next step page-faults on them again (30-40 ms for a 50 MB activation on these machines).
//! With purging off, the next step reuses the pages.
#![allow(unsafe_code)]

/// The allocator to declare in each binary: `#[global_allocator] static A: MiMalloc = MiMalloc;`.
pub use mimalloc::MiMalloc;

/// mimalloc v3's `mi_option_purge_delay` and `mi_option_allow_large_os_pages`.
const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;
const ALLOW_LARGE_OS_PAGES: libmimalloc_sys::mi_option_t = 6;

/// Keeps freed memory (no purging) and allows 2 MiB pages; call first thing in `main`.
pub fn tune() {
    // SAFETY: setting options is thread-safe in mimalloc and takes plain integers.
    unsafe {
        libmimalloc_sys::mi_option_set(PURGE_DELAY, -1);
        libmimalloc_sys::mi_option_set(ALLOW_LARGE_OS_PAGES, 1);
    }
}
