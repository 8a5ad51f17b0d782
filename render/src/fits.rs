//! Memory checked before it is spent: what a film of a given size costs where it is held,
//! and how much memory this machine (or the cgroup it runs in) has left, so that a render
//! that cannot fit is refused up front with the figures instead of allocating until the
//! kernel kills it (`--resolution 60000x60000` asks for ~140 GB).

use std::fmt;

/// Bytes per pixel the single-process render holds by its end: each tile's resolved
/// pixels and the image (12 + 12), then the EXR and the PNG being encoded (at most 12 + 4).
pub const SINGLE_PIXEL_BYTES: u64 = 40;
/// Bytes per pixel of a progressive single-process render (a preview, a time limit or a
/// noise target): the whole film's sums and moments (32 + 16), the image (12), then the
/// EXR and the PNG being encoded (at most 12 + 4).
pub const PROGRESSIVE_PIXEL_BYTES: u64 = 76;
/// Bytes per pixel of an Accum worker's film: four f64 sums and a u32 count.
pub const ACCUM_PIXEL_BYTES: u64 = 4 * 8 + 4;

/// Bytes a pixel of a distributed render in passes holds beside its Accum threads' films:
/// the sums of every pass so far and the batch statistics of the noise estimate
/// ([`crate::progressive::BatchNoise`]).
pub const PASSES_PIXEL_BYTES: u64 = 4 * 8 + 3 * 8;
/// Bytes per pixel an orchestrator holds while it assembles and writes the image: the
/// image and each pixel's count (12 + 4), the encoded EXR and PNG (about 8 + 1, at most
/// 16), besides one band (`bench/film-memory.sh` measured 29 at 8K).
pub const ASSEMBLY_PIXEL_BYTES: u64 = 32;
/// What an operator (or a `--processes` orchestrator) needs besides the images it
/// assembles: code, runtime, bag metadata, one film band.
pub const ORCHESTRATOR_BASE_BYTES: u64 = 256 << 20;

/// Memory a render needs that is not there.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct TooBig {
    /// What needs it (`a 60000x60000 film`, `the scene's treelets`).
    pub what: String,
    /// Where and how it is counted (`to render and write it, 40 bytes per pixel`).
    pub how: String,
    /// Bytes needed.
    pub need: u64,
    /// Bytes there are.
    pub have: u64,
    /// Where `have` comes from (`available on this machine`, `the operator's memory limit`).
    pub whose: String,
}

impl fmt::Display for TooBig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} needs about {} {}, but {} is {}",
            self.what,
            gib(self.need),
            self.how,
            self.whose,
            gib(self.have)
        )
    }
}

/// `12.3 GiB` (or MiB below a GiB).
pub fn gib(b: u64) -> String {
    if b >= 1 << 30 {
        format!("{:.1} GiB", b as f64 / (1u64 << 30) as f64)
    } else {
        format!("{} MiB", b >> 20)
    }
}

/// Refuse `need` bytes for `what` when they exceed `have`.
pub fn check(what: &str, how: &str, need: u64, have: u64, whose: &str) -> Result<(), TooBig> {
    if need <= have {
        return Ok(());
    }
    Err(TooBig {
        what: what.into(),
        how: how.into(),
        need,
        have,
        whose: whose.into(),
    })
}

/// Pixels of a `width` × `height` film.
pub fn pixels(width: u32, height: u32) -> u64 {
    width as u64 * height as u64
}

/// Memory this process may still take: the machine's `MemAvailable`, or less when the
/// cgroup it runs in (v2 `memory.max`, v1 `memory.limit_in_bytes`) has less headroom.
/// `None` where neither can be read (not Linux).
pub fn available_bytes() -> Option<u64> {
    let machine = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|s| meminfo_available(&s));
    let cgroup = cgroup_headroom();
    match (machine, cgroup) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// `MemAvailable` of a `/proc/meminfo` text, in bytes.
fn meminfo_available(text: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Limit minus usage of this process's memory cgroup, if it has a limit.
fn cgroup_headroom() -> Option<u64> {
    let own = std::fs::read_to_string("/proc/self/cgroup").ok()?;
    for line in own.lines() {
        let mut f = line.splitn(3, ':');
        let (_, controllers, path) = (f.next()?, f.next()?, f.next()?);
        let (limit, usage) = if controllers.is_empty() {
            let d = format!("/sys/fs/cgroup{path}");
            (format!("{d}/memory.max"), format!("{d}/memory.current"))
        } else if controllers.split(',').any(|c| c == "memory") {
            // In a container the cgroup's own directory is usually the mount's root.
            let d = [
                "/sys/fs/cgroup/memory".to_string(),
                format!("/sys/fs/cgroup/memory{path}"),
            ]
            .into_iter()
            .rev()
            .find(|d| std::path::Path::new(&format!("{d}/memory.limit_in_bytes")).exists())?;
            (
                format!("{d}/memory.limit_in_bytes"),
                format!("{d}/memory.usage_in_bytes"),
            )
        } else {
            continue;
        };
        let read =
            |p: &str| -> Option<u64> { std::fs::read_to_string(p).ok()?.trim().parse().ok() };
        let limit = read(&limit)?; // "max" (no limit) does not parse
        // v1 writes "no limit" as a huge number.
        if limit >= 1 << 60 {
            return None;
        }
        return Some(limit.saturating_sub(read(&usage).unwrap_or(0)));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_film_too_big_for_the_memory_is_refused_with_the_figures() {
        let need = pixels(60000, 60000) * SINGLE_PIXEL_BYTES;
        let e = check(
            "a 60000x60000 film",
            "to render and write (40 bytes per pixel)",
            need,
            24 << 30,
            "the memory available on this machine",
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "a 60000x60000 film needs about 134.1 GiB to render and write (40 bytes per pixel), but the memory available on this machine is 24.0 GiB"
        );
        assert!(check("a film", "", 10 << 20, 10 << 20, "x").is_ok());
        assert_eq!(gib(300 << 20), "300 MiB");
    }

    #[test]
    fn available_memory_is_read_from_meminfo() {
        let text = "MemTotal:       24576000 kB\nMemFree:  100 kB\nMemAvailable:   20000000 kB\n";
        assert_eq!(meminfo_available(text), Some(20_000_000 * 1024));
        assert_eq!(meminfo_available("MemTotal: 1 kB\n"), None);
        // On this machine there is some, and not more than the machine has.
        let have = available_bytes().expect("Linux");
        assert!(have > 0);
        let total = std::fs::read_to_string("/proc/meminfo").unwrap();
        let total: u64 = total
            .lines()
            .next()
            .unwrap()
            .split_whitespace()
            .nth(1)
            .unwrap()
            .parse()
            .unwrap();
        assert!(have <= total * 1024);
    }
}
