//! Process CPU time, for the statistics (throughput per CPU-second is the honest
//! measure on a shared machine).

/// User + system CPU seconds used by this process so far.
pub fn process_cpu_seconds() -> f64 {
    #[cfg(unix)]
    {
        let mut ru = std::mem::MaybeUninit::<libc::rusage>::zeroed();
        // SAFETY: getrusage fills the struct we pass; RUSAGE_SELF is always valid.
        let rc = unsafe { libc::getrusage(libc::RUSAGE_SELF, ru.as_mut_ptr()) };
        if rc != 0 {
            return 0.0;
        }
        // SAFETY: initialised by the successful call above.
        let ru = unsafe { ru.assume_init() };
        let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
        tv(ru.ru_utime) + tv(ru.ru_stime)
    }
    #[cfg(not(unix))]
    {
        0.0
    }
}

/// Resident memory of this process now, split by what backs it: `RssAnon` (its own
/// allocations) and `RssFile` (mapped files: the binary, and a prepared scene's
/// treelets, which the page cache holds and can drop and read again), in bytes, from
/// `/proc/self/status`; `None` where that is not available.
pub fn rss_split_bytes() -> Option<(u64, u64)> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let field = |name: &str| {
        s.lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
            .map(|kb| kb * 1024)
    };
    Some((field("RssAnon:")?, field("RssFile:")?))
}

/// Peak resident memory of this process in bytes: `VmHWM` from `/proc/self/status`
/// (its own high-water mark since exec; `getrusage`'s `ru_maxrss` would also count the
/// parent's memory at fork), else `ru_maxrss`; 0 if neither is known.
pub fn peak_rss_bytes() -> u64 {
    if let Ok(s) = std::fs::read_to_string("/proc/self/status")
        && let Some(kb) = s
            .lines()
            .find_map(|l| l.strip_prefix("VmHWM:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
    {
        return kb * 1024;
    }
    #[cfg(unix)]
    {
        let mut ru = std::mem::MaybeUninit::<libc::rusage>::zeroed();
        // SAFETY: as in process_cpu_seconds.
        let rc = unsafe { libc::getrusage(libc::RUSAGE_SELF, ru.as_mut_ptr()) };
        if rc != 0 {
            return 0;
        }
        // SAFETY: initialised by the successful call above.
        let ru = unsafe { ru.assume_init() };
        // Linux reports kilobytes.
        ru.ru_maxrss.max(0) as u64 * 1024
    }
    #[cfg(not(unix))]
    {
        0
    }
}

/// Reset this process's peak resident memory (`VmHWM`) to what it holds now (Linux's
/// `/proc/self/clear_refs`), so that a later [`peak_rss_bytes`] is the peak of what came
/// after: one stage's peak, not the whole run's. Returns whether it was reset.
pub fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", b"5").is_ok()
}

/// Hand memory the allocator keeps free back to the system (glibc's `malloc_trim`), so
/// what a worker freed when it dropped one phase's treelets does not count against its
/// memory budget in the next. A no-op elsewhere.
pub fn release_free_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only walks the allocator's own free lists.
    unsafe {
        libc::malloc_trim(0);
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn peak_memory_grows_with_what_the_process_touched() {
        let before = super::peak_rss_bytes();
        assert!(before > 0);
        let v = vec![1u8; 64 << 20];
        std::hint::black_box(&v);
        let after = super::peak_rss_bytes();
        assert!(after >= before + (60 << 20), "{before} → {after}");
    }
}
