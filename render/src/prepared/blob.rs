//! The blob container: a versioned, checksummed file of typed sections that loads with a
//! read and a few bounds-checked slice casts (no per-object parsing).
//!
//! Layout (all little-endian, see `docs/format.md`):
//! * a 64-byte [`Header`]: magic, format version, blob kind, id, section count, payload
//!   length, an xxh3-64 checksum of everything after the header, and an xxh3-64 check of
//!   the header's own first 56 bytes;
//! * the section table: one 32-byte [`SectionEntry`] per section;
//! * the sections' data, each starting on a 64-byte boundary.

use bytemuck::{Pod, Zeroable};
use xxhash_rust::xxh3::{xxh3_64, xxh3_128};

/// First bytes of every blob.
pub const MAGIC: [u8; 8] = *b"RFBLOB\0\x01";
/// The container format version this code writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// Alignment of every section (a cache line; also enough for AVX2 loads).
pub const ALIGN: usize = 64;

/// What a blob holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum BlobKind {
    /// Part of the scene's BVHs with the geometry and small images they need.
    Treelet = 1,
    /// Images (or tiles of images) too big to copy into treelets.
    TexturePartition = 2,
}

/// The fixed-size start of a blob.
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
#[repr(C)]
pub struct Header {
    /// [`MAGIC`].
    pub magic: [u8; 8],
    /// [`FORMAT_VERSION`].
    pub version: u32,
    /// A [`BlobKind`].
    pub kind: u32,
    /// Treelet or partition id.
    pub id: u32,
    /// Number of sections.
    pub n_sections: u32,
    /// Bytes after the header (section table and data).
    pub payload_len: u64,
    /// xxh3-64 of the payload.
    pub payload_checksum: u64,
    reserved: [u64; 2],
    /// xxh3-64 of the header's first 56 bytes.
    pub header_check: u64,
}

/// Where one section is.
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
#[repr(C)]
pub struct SectionEntry {
    /// Section kind (a `SEC_*` constant of the blob kind).
    pub kind: u32,
    /// Size of one element in bytes.
    pub elem_size: u32,
    /// Offset from the start of the blob (a multiple of [`ALIGN`]).
    pub offset: u64,
    /// Number of elements.
    pub count: u64,
    reserved: u64,
}

/// A blob that is malformed, corrupt, truncated or of the wrong kind.
#[derive(Debug, thiserror::Error)]
#[error("blob '{name}': {msg}")]
pub struct BlobError {
    /// The blob's name.
    pub name: String,
    /// What is wrong.
    pub msg: String,
}

fn err(name: &str, msg: impl Into<String>) -> BlobError {
    BlobError {
        name: name.to_string(),
        msg: msg.into(),
    }
}

/// The content name of blob bytes: the xxh3-128 of the whole blob in hex, plus `.blob`.
pub fn content_name(bytes: &[u8]) -> String {
    format!("{:032x}.blob", xxh3_128(bytes))
}

/// Builds a blob section by section. Sections are borrowed until [`BlobWriter::finish`]
/// copies them into the blob, so that a treelet's contents are held once beside it.
pub struct BlobWriter<'a> {
    kind: BlobKind,
    id: u32,
    sections: Vec<(u32, u32, &'a [u8], u64)>,
}

impl<'a> BlobWriter<'a> {
    /// An empty blob of `kind` with `id`.
    pub fn new(kind: BlobKind, id: u32) -> BlobWriter<'a> {
        BlobWriter {
            kind,
            id,
            sections: Vec::new(),
        }
    }

    /// Append a section of `Pod` elements.
    pub fn add<T: Pod>(&mut self, kind: u32, data: &'a [T]) {
        self.sections.push((
            kind,
            std::mem::size_of::<T>() as u32,
            bytemuck::cast_slice(data),
            data.len() as u64,
        ));
    }

    /// Bytes the finished blob will take.
    pub fn len(&self) -> usize {
        let mut n = align(
            std::mem::size_of::<Header>()
                + self.sections.len() * std::mem::size_of::<SectionEntry>(),
        );
        for s in &self.sections {
            n = align(n + s.2.len());
        }
        n
    }

    /// Whether no section was added.
    pub fn is_empty(&self) -> bool {
        self.sections.is_empty()
    }

    /// The finished blob.
    pub fn finish(self) -> Vec<u8> {
        let hdr = std::mem::size_of::<Header>();
        let table = self.sections.len() * std::mem::size_of::<SectionEntry>();
        let mut out = vec![0u8; self.len()];
        let mut off = align(hdr + table);
        let mut entries = Vec::with_capacity(self.sections.len());
        for (kind, elem, data, count) in &self.sections {
            out[off..off + data.len()].copy_from_slice(data);
            entries.push(SectionEntry {
                kind: *kind,
                elem_size: *elem,
                offset: off as u64,
                count: *count,
                reserved: 0,
            });
            off = align(off + data.len());
        }
        out[hdr..hdr + table].copy_from_slice(bytemuck::cast_slice(&entries));
        let mut h = Header {
            magic: MAGIC,
            version: FORMAT_VERSION,
            kind: self.kind as u32,
            id: self.id,
            n_sections: self.sections.len() as u32,
            payload_len: (out.len() - hdr) as u64,
            payload_checksum: xxh3_64(&out[hdr..]),
            reserved: [0; 2],
            header_check: 0,
        };
        h.header_check = xxh3_64(&bytemuck::bytes_of(&h)[..56]);
        out[..hdr].copy_from_slice(bytemuck::bytes_of(&h));
        out
    }
}

fn align(n: usize) -> usize {
    n.div_ceil(ALIGN) * ALIGN
}

/// A validated blob, borrowing its bytes.
pub struct Blob<'a> {
    name: String,
    bytes: &'a [u8],
    header: Header,
    sections: &'a [SectionEntry],
}

/// Where a section is in its blob (for views that own the bytes).
#[derive(Clone, Copy, Debug)]
pub struct SectionRange {
    /// Section kind.
    pub kind: u32,
    /// Byte offset.
    pub offset: usize,
    /// Elements.
    pub count: usize,
    /// Bytes per element.
    pub elem_size: usize,
}

impl<'a> Blob<'a> {
    /// Check a blob completely: magic, version, kind, lengths, both checksums and every
    /// section's bounds. `bytes` must start on a 64-byte boundary (as the stores return
    /// them) so that sections can be used in place.
    pub fn parse(bytes: &'a [u8], name: &str, kind: BlobKind) -> Result<Blob<'a>, BlobError> {
        let hdr = std::mem::size_of::<Header>();
        if bytes.len() < hdr {
            return Err(err(
                name,
                format!(
                    "truncated: {} bytes, the header alone is {hdr}",
                    bytes.len()
                ),
            ));
        }
        if !(bytes.as_ptr() as usize).is_multiple_of(ALIGN) {
            return Err(err(name, "buffer is not 64-byte aligned"));
        }
        let header: Header = bytemuck::pod_read_unaligned(&bytes[..hdr]);
        if header.magic != MAGIC {
            return Err(err(name, "not a rayfarm blob (bad magic)"));
        }
        if xxh3_64(&bytes[..56]) != header.header_check {
            return Err(err(name, "header checksum mismatch (corrupt header)"));
        }
        if header.version != FORMAT_VERSION {
            return Err(err(
                name,
                format!(
                    "format version {} (this build reads {FORMAT_VERSION})",
                    header.version
                ),
            ));
        }
        if header.kind != kind as u32 {
            return Err(err(
                name,
                format!("is blob kind {}, expected {}", header.kind, kind as u32),
            ));
        }
        let want = hdr as u64 + header.payload_len;
        if bytes.len() as u64 != want {
            return Err(err(
                name,
                format!(
                    "truncated or padded: {} bytes, the header says {want}",
                    bytes.len()
                ),
            ));
        }
        if xxh3_64(&bytes[hdr..]) != header.payload_checksum {
            return Err(err(name, "payload checksum mismatch (corrupt data)"));
        }
        let table_end = hdr + header.n_sections as usize * std::mem::size_of::<SectionEntry>();
        if table_end > bytes.len() {
            return Err(err(name, "section table runs past the end"));
        }
        let sections: &[SectionEntry] = bytemuck::try_cast_slice(&bytes[hdr..table_end])
            .map_err(|_| err(name, "misaligned section table"))?;
        for (i, s) in sections.iter().enumerate() {
            let len = s.count.checked_mul(s.elem_size as u64);
            let end = len.and_then(|l| l.checked_add(s.offset));
            if s.offset % ALIGN as u64 != 0
                || s.offset < table_end as u64
                || end.is_none_or(|e| e > bytes.len() as u64)
            {
                return Err(err(
                    name,
                    format!("section {i} (kind {}) lies outside the blob", s.kind),
                ));
            }
        }
        Ok(Blob {
            name: name.to_string(),
            bytes,
            header,
            sections,
        })
    }

    /// The validated section table.
    pub fn ranges(&self) -> Vec<SectionRange> {
        self.sections
            .iter()
            .map(|s| SectionRange {
                kind: s.kind,
                offset: s.offset as usize,
                count: s.count as usize,
                elem_size: s.elem_size as usize,
            })
            .collect()
    }

    /// The blob's id from its header.
    pub fn id(&self) -> u32 {
        self.header.id
    }

    /// The blob's name (for messages).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Section `kind` as a slice of `T` (empty if the blob has no such section).
    pub fn section<T: Pod>(&self, kind: u32) -> Result<&'a [T], BlobError> {
        let Some(s) = self.sections.iter().find(|s| s.kind == kind) else {
            return Ok(&[]);
        };
        if s.elem_size as usize != std::mem::size_of::<T>() {
            return Err(err(
                &self.name,
                format!(
                    "section kind {kind} has {}-byte elements, expected {}",
                    s.elem_size,
                    std::mem::size_of::<T>()
                ),
            ));
        }
        let start = s.offset as usize;
        let bytes = &self.bytes[start..start + s.count as usize * s.elem_size as usize];
        bytemuck::try_cast_slice(bytes)
            .map_err(|e| err(&self.name, format!("section kind {kind}: {e}")))
    }
}

/// The bytes of a blob held in memory: fetched from a store, read into an aligned buffer,
/// or mapped from a file (then the blob is the page cache itself: no copy at all).
pub enum BlobBytes {
    /// Owned bytes (must be 64-byte aligned to be used in place).
    Owned(Box<dyn AsRef<[u8]> + Send + Sync>),
    /// A read-only private mapping of a file.
    Mapped(memmap2::Mmap),
}

impl BlobBytes {
    /// Map a file read-only, populating the mapping from the page cache up front.
    pub fn map_file(path: &std::path::Path) -> std::io::Result<BlobBytes> {
        let f = std::fs::File::open(path)?;
        // SAFETY: the mapping is read-only and private; blobs are written once under their
        // content name and never modified in place (a store replaces them by renaming).
        let m = unsafe { memmap2::MmapOptions::new().populate().map(&f)? };
        Ok(BlobBytes::Mapped(m))
    }

    /// Give back the memory of `part` (a range of these bytes that will not be read
    /// again, such as pixels copied out into images): a mapping drops the whole pages
    /// inside it from the process (a later read would fault them in again, unchanged);
    /// owned bytes stay as they are.
    pub fn release(&self, part: &[u8]) {
        let BlobBytes::Mapped(m) = self else {
            return;
        };
        let page = 4096usize;
        let base = m.as_ptr() as usize;
        let at = (part.as_ptr() as usize).wrapping_sub(base);
        let end = at.wrapping_add(part.len());
        if at > m.len() || end > m.len() || end < at {
            return;
        }
        let (from, to) = (at.next_multiple_of(page), end / page * page);
        if to <= from {
            return;
        }
        // SAFETY: a read-only mapping of a file that is never written in place: dropping
        // its pages only makes the next read fault them in again from the page cache (or
        // the file), unchanged; nothing here holds a mutable view of them.
        let _ = unsafe {
            m.unchecked_advise_range(memmap2::UncheckedAdvice::DontNeed, from, to - from)
        };
    }
}

impl AsRef<[u8]> for BlobBytes {
    fn as_ref(&self) -> &[u8] {
        match self {
            BlobBytes::Owned(b) => (**b).as_ref(),
            BlobBytes::Mapped(m) => m,
        }
    }
}

/// 64-byte aligned owned bytes (blobs read from a store or a file).
#[derive(Clone, Default)]
pub struct AlignedBuf {
    words: Vec<Aligned64>,
    len: usize,
}

#[derive(Clone, Copy, Pod, Zeroable)]
#[repr(C, align(64))]
struct Aligned64([u8; 64]);

impl AsRef<[u8]> for AlignedBuf {
    fn as_ref(&self) -> &[u8] {
        self.as_slice()
    }
}

impl AlignedBuf {
    /// Copy `data` into aligned storage.
    pub fn from_slice(data: &[u8]) -> AlignedBuf {
        let mut b = AlignedBuf::zeroed(data.len());
        b.as_mut_slice().copy_from_slice(data);
        b
    }

    /// `len` zero bytes.
    pub fn zeroed(len: usize) -> AlignedBuf {
        AlignedBuf {
            words: vec![Aligned64([0; 64]); len.div_ceil(64)],
            len,
        }
    }

    /// Read a whole file.
    pub fn read_file(path: &std::path::Path) -> std::io::Result<AlignedBuf> {
        use std::io::Read;
        let mut f = std::fs::File::open(path)?;
        let len = f.metadata()?.len() as usize;
        let mut b = AlignedBuf::zeroed(len);
        f.read_exact(b.as_mut_slice())?;
        Ok(b)
    }

    /// The bytes.
    pub fn as_slice(&self) -> &[u8] {
        &bytemuck::cast_slice(&self.words)[..self.len]
    }

    /// The bytes, mutably.
    pub fn as_mut_slice(&mut self) -> &mut [u8] {
        let len = self.len;
        &mut bytemuck::cast_slice_mut(&mut self.words)[..len]
    }

    /// Length in bytes.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether it is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// Section `kind` of validated blob bytes, as a slice of `T` (see [`Blob::ranges`]).
pub fn section_in<'a, T: Pod>(
    bytes: &'a [u8],
    ranges: &[SectionRange],
    kind: u32,
    name: &str,
) -> Result<&'a [T], BlobError> {
    let Some(s) = ranges.iter().find(|s| s.kind == kind) else {
        return Ok(&[]);
    };
    if s.elem_size != std::mem::size_of::<T>() {
        return Err(err(
            name,
            format!(
                "section kind {kind} has {}-byte elements, expected {}",
                s.elem_size,
                std::mem::size_of::<T>()
            ),
        ));
    }
    let b = bytes
        .get(s.offset..s.offset + s.count * s.elem_size)
        .ok_or_else(|| err(name, "section out of range"))?;
    bytemuck::try_cast_slice(b).map_err(|e| err(name, format!("section kind {kind}: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Vec<u8> {
        let mut w = BlobWriter::new(BlobKind::Treelet, 7);
        w.add(1, &[1u32, 2, 3]);
        w.add(2, &[1.5f32; 100]);
        w.add(3, &[0u64; 0]);
        w.finish()
    }

    #[test]
    fn round_trip() {
        let buf = AlignedBuf::from_slice(&sample());
        let b = Blob::parse(buf.as_slice(), "x", BlobKind::Treelet).unwrap();
        assert_eq!(b.id(), 7);
        assert_eq!(b.section::<u32>(1).unwrap(), &[1, 2, 3]);
        assert_eq!(b.section::<f32>(2).unwrap(), &[1.5; 100]);
        assert!(b.section::<u64>(3).unwrap().is_empty());
        assert!(b.section::<u32>(99).unwrap().is_empty());
        assert!(b.section::<u64>(1).is_err(), "element size is checked");
        assert!(Blob::parse(buf.as_slice(), "x", BlobKind::TexturePartition).is_err());
    }

    #[test]
    fn every_flipped_byte_and_every_truncation_is_detected() {
        let good = sample();
        for i in 0..good.len() {
            let mut bad = good.clone();
            bad[i] ^= 0x20;
            let buf = AlignedBuf::from_slice(&bad);
            let e = Blob::parse(buf.as_slice(), "b", BlobKind::Treelet).err();
            assert!(e.is_some(), "flipped byte {i} not detected");
            assert!(e.unwrap().to_string().starts_with("blob 'b': "));
        }
        for n in 0..good.len() {
            let buf = AlignedBuf::from_slice(&good[..n]);
            assert!(
                Blob::parse(buf.as_slice(), "b", BlobKind::Treelet).is_err(),
                "truncation to {n}"
            );
        }
        assert_ne!(content_name(&good), content_name(&good[1..]));
    }
}
