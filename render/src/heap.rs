//! Handing freed heap memory back to the system between the stages of a long job.
//!
//! glibc's allocator keeps freed chunks below its (adaptive, up to 32 MiB) mmap threshold
//! in its arenas: a job that builds or fills one large thing after another (BLASes while
//! a scene is prepared, treelets while they are written) reuses them imperfectly, and its
//! resident memory creeps up towards the sum of what it ever held. Trimming once a stage
//! is done returns every free page to the system (a few milliseconds).

/// Return the allocator's free pages to the system (glibc's `malloc_trim`; elsewhere
/// nothing).
pub fn return_freed() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only releases memory the allocator holds free.
    unsafe {
        libc::malloc_trim(0);
    }
}
