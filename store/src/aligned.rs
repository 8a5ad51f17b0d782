//! 64-byte-aligned owned byte buffers.
//!
//! Blobs read from a store are cast section by section to `Pod` types (BVH nodes,
//! triangles, ...) by their users. A `Vec<u8>` only guarantees alignment 1, so a cast
//! could fail or need a copy; [`AlignedBytes`] guarantees [`ALIGN`] bytes, enough for any
//! SIMD-friendly node layout.

use std::alloc::{self, Layout};
use std::fmt;
use std::ops::{Deref, DerefMut};
use std::ptr::NonNull;

/// Alignment in bytes of every [`AlignedBytes`] buffer (a cache line, and the largest
/// alignment a rayfarm `Pod` section needs).
pub const ALIGN: usize = 64;

/// A type with the alignment of [`ALIGN`], used only for its dangling pointer.
#[repr(C, align(64))]
struct AlignUnit([u8; ALIGN]);

/// 64-byte-aligned owned bytes, so callers can cast sections to Pod types without copying.
///
/// The buffer has a fixed length set at creation. The empty buffer allocates nothing but
/// still reports an aligned (dangling) pointer, so casts of empty sections work too.
pub struct AlignedBytes {
    ptr: NonNull<u8>,
    len: usize,
    /// The anonymous mapping holding a buffer of [`MAP_BYTES`] or more (`ptr` points into
    /// it), unmapped when the buffer is dropped.
    map: Option<memmap2::MmapMut>,
}

/// Buffers of at least this many bytes get a memory mapping of their own rather than
/// heap memory: the allocator keeps freed heap chunks of up to 32 MiB for reuse (its
/// mmap threshold adapts upward after such frees), so a loader that fetches blob after
/// blob and drops each once copied would hold every blob it ever fetched, fragmented
/// among the scene's own allocations, instead of returning it.
pub const MAP_BYTES: usize = 1 << 20;

// SAFETY: `AlignedBytes` uniquely owns its allocation, like `Vec<u8>`; shared access only
// hands out `&[u8]`, mutation needs `&mut self`.
unsafe impl Send for AlignedBytes {}
// SAFETY: see `Send`; `&AlignedBytes` gives read-only access to plain bytes.
unsafe impl Sync for AlignedBytes {}

impl AlignedBytes {
    /// The empty buffer (no allocation), for empty blobs.
    pub fn new() -> Self {
        Self {
            ptr: NonNull::<AlignUnit>::dangling().cast::<u8>(),
            len: 0,
            map: None,
        }
    }

    /// A zero-filled buffer of `len` bytes, for readers that fill it in place.
    ///
    /// # Panics
    /// Aborts or panics like `Vec` does when the allocation fails or `len` is too large
    /// for the address space; use [`AlignedBytes::try_with_len_zeroed`] for sizes that come
    /// from outside (a server's Content-Length).
    pub fn with_len_zeroed(len: usize) -> Self {
        match Self::try_with_len_zeroed(len) {
            Some(buf) => buf,
            None => match Layout::from_size_align(len, ALIGN) {
                Ok(layout) => alloc::handle_alloc_error(layout),
                Err(_) => panic!("AlignedBytes: length {len} exceeds the address space"),
            },
        }
    }

    /// Like [`AlignedBytes::with_len_zeroed`] but returns `None` instead of aborting when
    /// the memory cannot be had, so a store can report a clear error for huge blobs.
    pub fn try_with_len_zeroed(len: usize) -> Option<Self> {
        if len == 0 {
            return Some(Self::new());
        }
        if len >= MAP_BYTES {
            // Anonymous mappings are zeroed and page-aligned (a multiple of ALIGN).
            let mut map = memmap2::MmapMut::map_anon(len).ok()?;
            let ptr = NonNull::new(map.as_mut_ptr())?;
            return Some(Self {
                ptr,
                len,
                map: Some(map),
            });
        }
        let layout = Layout::from_size_align(len, ALIGN).ok()?;
        // SAFETY: `layout` has a non-zero size (checked above).
        let raw = unsafe { alloc::alloc_zeroed(layout) };
        NonNull::new(raw).map(|ptr| Self {
            ptr,
            len,
            map: None,
        })
    }

    /// An aligned copy of `data`, for callers that have bytes in an unaligned buffer.
    pub fn from_slice(data: &[u8]) -> Self {
        let mut buf = Self::with_len_zeroed(data.len());
        buf.as_mut_slice().copy_from_slice(data);
        buf
    }

    /// The bytes; the slice starts at a multiple of [`ALIGN`].
    pub fn as_slice(&self) -> &[u8] {
        // SAFETY: `ptr` is valid for `len` initialised bytes (zeroed at allocation) or is
        // a dangling aligned pointer with `len == 0`; we own the allocation.
        unsafe { std::slice::from_raw_parts(self.ptr.as_ptr(), self.len) }
    }

    /// The bytes, writable, for readers that fill the buffer in place.
    pub fn as_mut_slice(&mut self) -> &mut [u8] {
        // SAFETY: as in `as_slice`, and `&mut self` guarantees exclusive access.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.as_ptr(), self.len) }
    }

    /// Number of bytes.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the buffer holds no bytes.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl Drop for AlignedBytes {
    fn drop(&mut self) {
        // A mapped buffer is unmapped when `map` drops, after this.
        if self.len != 0 && self.map.is_none() {
            // SAFETY: allocated in `try_with_len_zeroed` with exactly this layout (it was
            // valid then, so it is now).
            unsafe {
                let layout = Layout::from_size_align_unchecked(self.len, ALIGN);
                alloc::dealloc(self.ptr.as_ptr(), layout);
            }
        }
    }
}

impl Default for AlignedBytes {
    fn default() -> Self {
        Self::new()
    }
}

impl Clone for AlignedBytes {
    fn clone(&self) -> Self {
        Self::from_slice(self.as_slice())
    }
}

impl Deref for AlignedBytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        self.as_slice()
    }
}

impl DerefMut for AlignedBytes {
    fn deref_mut(&mut self) -> &mut [u8] {
        self.as_mut_slice()
    }
}

impl AsRef<[u8]> for AlignedBytes {
    fn as_ref(&self) -> &[u8] {
        self.as_slice()
    }
}

impl PartialEq for AlignedBytes {
    fn eq(&self, other: &Self) -> bool {
        self.as_slice() == other.as_slice()
    }
}

impl Eq for AlignedBytes {}

impl fmt::Debug for AlignedBytes {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "AlignedBytes({} bytes)", self.len)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn is_aligned(b: &AlignedBytes) -> bool {
        (b.as_slice().as_ptr() as usize).is_multiple_of(ALIGN)
    }

    #[test]
    fn every_size_is_aligned_and_zeroed() {
        for len in [0usize, 1, 3, 63, 64, 65, 4095, 1 << 20, (1 << 20) + 7] {
            let b = AlignedBytes::with_len_zeroed(len);
            assert!(is_aligned(&b), "len {len}");
            assert_eq!(b.len(), len);
            assert_eq!(b.is_empty(), len == 0);
            assert!(b.iter().all(|&x| x == 0), "len {len}");
        }
        assert!(is_aligned(&AlignedBytes::new()));
        assert!(is_aligned(&AlignedBytes::default()));
    }

    #[test]
    fn from_slice_and_clone_copy_contents() {
        let data: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
        // Deliberately unaligned source.
        let b = AlignedBytes::from_slice(&data[1..]);
        assert!(is_aligned(&b));
        assert_eq!(b.as_slice(), &data[1..]);
        let c = b.clone();
        assert!(is_aligned(&c));
        assert_eq!(c, b);
        assert_ne!(c.as_slice().as_ptr(), b.as_slice().as_ptr());
    }

    #[test]
    fn mutation_is_visible() {
        let mut b = AlignedBytes::with_len_zeroed(8);
        b.as_mut_slice()[3] = 9;
        b[7] = 1;
        assert_eq!(b.as_slice(), &[0, 0, 0, 9, 0, 0, 0, 1]);
    }

    #[test]
    fn impossible_size_is_reported_not_aborted() {
        assert!(AlignedBytes::try_with_len_zeroed(usize::MAX - 10).is_none());
    }

    #[test]
    fn send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<AlignedBytes>();
    }
}
