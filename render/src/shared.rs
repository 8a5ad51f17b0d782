//! Arrays that are either owned or a range of a loaded blob, read the same way.
//!
//! A prepared scene's treelets already hold its BVH nodes, triangle blocks and mesh
//! arrays in the layout the renderer reads (aligned `Pod` sections). A single-process
//! render of a prepared scene keeps the blobs (mapped files, or the buffers fetched) and
//! points into them instead of copying every array out: the scene is held once, not
//! twice. Everything else (scenes built from pbrt files, edits) owns a `Vec`.

use crate::prepared::BlobBytes;
use bytemuck::Pod;
use std::ptr::NonNull;
use std::sync::Arc;

/// A read-only array of `T` held either as a `Vec` or as a range of a shared blob; it
/// dereferences to `&[T]` without a branch (the pointer is kept beside its owner).
pub struct Shared<T: Pod> {
    ptr: NonNull<T>,
    len: usize,
    owner: Owner<T>,
}

enum Owner<T> {
    Vec(Vec<T>),
    Blob(Arc<BlobBytes>),
}

// SAFETY: a `Shared` only ever reads its elements; its owner (a `Vec` or an `Arc` of an
// immutable buffer) is `Send + Sync` when `T` is, and the pointer is into that owner.
unsafe impl<T: Pod + Send + Sync> Send for Shared<T> {}
// SAFETY: as above: shared access is read-only.
unsafe impl<T: Pod + Send + Sync> Sync for Shared<T> {}

/// A blob range that is not a whole, aligned array of the element type.
#[derive(Debug, thiserror::Error)]
#[error(
    "bytes {start}..{end} of a {len}-byte blob are not an aligned array of {size}-byte elements"
)]
pub struct SharedRangeError {
    /// First byte.
    pub start: usize,
    /// One past the last byte.
    pub end: usize,
    /// Size of the blob.
    pub len: usize,
    /// Element size.
    pub size: usize,
}

impl<T: Pod> Shared<T> {
    /// Elements `at..at + n` of `items`, which must lie in `blob` (a section of it,
    /// validated by the caller); the array then points into the blob.
    pub fn in_blob(blob: &Arc<BlobBytes>, items: &[T]) -> Result<Shared<T>, SharedRangeError> {
        let bytes: &[u8] = (**blob).as_ref();
        let base = bytes.as_ptr() as usize;
        let start = (items.as_ptr() as usize).wrapping_sub(base);
        let end = start.wrapping_add(std::mem::size_of_val(items));
        let bad = || SharedRangeError {
            start,
            end,
            len: bytes.len(),
            size: std::mem::size_of::<T>(),
        };
        if start > bytes.len() || end > bytes.len() || end < start {
            return Err(bad());
        }
        if items.is_empty() {
            return Ok(Shared::default());
        }
        Ok(Shared {
            ptr: NonNull::from(&items[0]),
            len: items.len(),
            owner: Owner::Blob(blob.clone()),
        })
    }

    /// Whether the elements are in a blob rather than owned.
    pub fn is_shared(&self) -> bool {
        matches!(self.owner, Owner::Blob(_))
    }

    /// Bytes this array owns itself (a blob's range owns none: the blob is counted once,
    /// where it is held).
    pub fn owned_bytes(&self) -> usize {
        match &self.owner {
            Owner::Vec(v) => std::mem::size_of_val(&v[..]),
            Owner::Blob(_) => 0,
        }
    }

    /// The elements as a `Vec` (copied if they were in a blob).
    pub fn into_vec(self) -> Vec<T> {
        match self.owner {
            Owner::Vec(v) => v,
            Owner::Blob(_) => self.to_vec(),
        }
    }
}

impl<T: Pod> std::ops::Deref for Shared<T> {
    type Target = [T];
    #[inline(always)]
    fn deref(&self) -> &[T] {
        // SAFETY: `ptr..ptr + len` is either the owned `Vec`'s buffer (which no method
        // changes: the array is read-only, and moving a `Vec` does not move its buffer)
        // or a range checked to lie in the blob (`in_blob`), which the `Arc` keeps alive
        // and which never moves or changes (a mapping, or a boxed buffer behind the `Arc`).
        unsafe { std::slice::from_raw_parts(self.ptr.as_ptr(), self.len) }
    }
}

impl<'a, T: Pod> IntoIterator for &'a Shared<T> {
    type Item = &'a T;
    type IntoIter = std::slice::Iter<'a, T>;
    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}

impl<T: Pod> From<Vec<T>> for Shared<T> {
    fn from(v: Vec<T>) -> Shared<T> {
        // A `Vec`'s pointer is never null (dangling and aligned when it is empty).
        let ptr = NonNull::new(v.as_ptr() as *mut T).unwrap_or(NonNull::dangling());
        Shared {
            ptr,
            len: v.len(),
            owner: Owner::Vec(v),
        }
    }
}

impl<T: Pod> FromIterator<T> for Shared<T> {
    fn from_iter<I: IntoIterator<Item = T>>(iter: I) -> Shared<T> {
        Shared::from(iter.into_iter().collect::<Vec<T>>())
    }
}

impl<T: Pod> Default for Shared<T> {
    fn default() -> Shared<T> {
        Shared::from(Vec::new())
    }
}

impl<T: Pod> Clone for Shared<T> {
    fn clone(&self) -> Shared<T> {
        match &self.owner {
            Owner::Vec(v) => Shared::from(v.clone()),
            Owner::Blob(b) => Shared {
                ptr: self.ptr,
                len: self.len,
                owner: Owner::Blob(b.clone()),
            },
        }
    }
}

impl<T: Pod + std::fmt::Debug> std::fmt::Debug for Shared<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

impl<T: Pod + PartialEq> PartialEq for Shared<T> {
    fn eq(&self, other: &Shared<T>) -> bool {
        **self == **other
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::prepared::AlignedBuf;

    fn blob(words: &[u32]) -> Arc<BlobBytes> {
        let mut b = AlignedBuf::zeroed(words.len() * 4);
        b.as_mut_slice()
            .copy_from_slice(bytemuck::cast_slice(words));
        Arc::new(BlobBytes::Owned(Box::new(b)))
    }

    #[test]
    fn a_range_of_a_blob_reads_its_elements_without_a_copy_and_keeps_the_blob() {
        let b = blob(&[1, 2, 3, 4, 5]);
        let all: &[u32] = bytemuck::cast_slice((*b).as_ref());
        let s = Shared::in_blob(&b, &all[1..4]).unwrap();
        assert_eq!(&*s, &[2, 3, 4]);
        assert!(s.is_shared());
        assert_eq!(s.owned_bytes(), 0);
        assert_eq!(s.as_ptr(), all[1..].as_ptr(), "points into the blob");
        drop(b);
        let c = s.clone();
        assert_eq!(&*c, &[2, 3, 4], "the blob lives while a range of it does");
        assert_eq!(c.into_vec(), vec![2, 3, 4]);
    }

    #[test]
    fn a_slice_outside_the_blob_is_refused() {
        let b = blob(&[1, 2, 3]);
        let other = [7u32, 8];
        assert!(Shared::in_blob(&b, &other[..]).is_err());
    }

    #[test]
    fn an_owned_array_reads_its_vec_after_moves() {
        let v: Vec<u32> = (0..1000).collect();
        let s = Shared::from(v);
        let moved: Vec<Shared<u32>> = std::iter::once(s).collect();
        assert_eq!(moved[0].len(), 1000);
        assert_eq!(moved[0][999], 999);
        assert!(!moved[0].is_shared());
        assert_eq!(moved[0].owned_bytes(), 4000);
        assert!(Shared::<u32>::default().is_empty());
    }
}
