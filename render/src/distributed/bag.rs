//! Ray bags: batches of records bound for one service, sealed at a size threshold,
//! compressed, and checked on arrival.
//!
//! Layout: a 40-byte header (magic `RFBAG`, format version, codec, destination service,
//! record count, uncompressed and compressed lengths, bag id, xxh3-64 of the compressed
//! header fields and the payload), then the payload.

use super::records::{CodecError, Reader, Record, Spares, Writer};
use super::service::Service;

/// First bytes of a bag.
pub const BAG_MAGIC: [u8; 5] = *b"RFBAG";
/// Bag format version.
pub const BAG_VERSION: u8 = 2;
/// Header size.
pub const HEADER: usize = 40;

/// How a bag's payload is compressed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Codec {
    /// Stored as is.
    None,
    /// LZ4 (fast).
    Lz4,
    /// Zstandard at the given level (smaller).
    Zstd(i32),
}

impl Codec {
    fn code(self) -> u8 {
        match self {
            Codec::None => 0,
            Codec::Lz4 => 1,
            Codec::Zstd(_) => 2,
        }
    }

    /// Parse `none`, `lz4`, `zstd` or `zstd:LEVEL`.
    pub fn parse(s: &str) -> Option<Codec> {
        match s {
            "none" => Some(Codec::None),
            "lz4" => Some(Codec::Lz4),
            "zstd" => Some(Codec::Zstd(1)),
            _ => s
                .strip_prefix("zstd:")
                .and_then(|l| l.parse().ok())
                .map(Codec::Zstd),
        }
    }
}

/// A bag that cannot be used; the message names it.
#[derive(Debug, thiserror::Error)]
#[error("bag {id:016x}: {msg}")]
pub struct BagError {
    /// The bag's id.
    pub id: u64,
    /// What is wrong.
    pub msg: String,
}

/// xxh3-64 over the header fields before the checksum and the payload: a flipped bit
/// anywhere in a bag is caught.
fn checksum(head: &[u8], payload: &[u8]) -> u64 {
    let mut h = xxhash_rust::xxh3::Xxh3::new();
    h.update(&head[..32]);
    h.update(payload);
    h.digest()
}

/// Records being collected for one destination.
pub struct BagBuilder {
    /// Destination.
    pub dest: Service,
    w: Writer,
    count: u32,
    /// Rays (path and shadow) among the records.
    pub rays: u32,
    width: u32,
}

/// A sealed bag with what the orchestrator needs to know about it.
#[derive(Clone, Debug)]
pub struct SealedBag {
    /// Id (unique in the job).
    pub id: u64,
    /// Destination.
    pub dest: Service,
    /// Records.
    pub count: u32,
    /// Ray records.
    pub rays: u32,
    /// Payload bytes before compression.
    pub raw_bytes: u64,
    /// The whole bag as stored and sent.
    pub bytes: Vec<u8>,
}

impl BagBuilder {
    /// An empty bag for `dest`; `width` is the film width.
    pub fn new(dest: Service, width: u32) -> BagBuilder {
        BagBuilder {
            dest,
            w: Writer::default(),
            count: 0,
            rays: 0,
            width,
        }
    }

    /// Add a record.
    pub fn push(&mut self, r: &Record) {
        if matches!(r, Record::Ray(_)) {
            self.rays += 1;
        }
        r.encode(&mut self.w, self.width);
        self.count += 1;
    }

    /// Uncompressed payload size so far.
    pub fn len(&self) -> usize {
        self.w.len()
    }

    /// Whether nothing was added.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Compress and seal as bag `id`; the builder is emptied for reuse.
    pub fn seal(&mut self, id: u64, codec: Codec) -> SealedBag {
        let raw = self.w.finish();
        let payload = match codec {
            Codec::None => raw.clone(),
            Codec::Lz4 => lz4_flex::compress(&raw),
            Codec::Zstd(level) => zstd::bulk::compress(&raw, level).unwrap_or_else(|_| raw.clone()),
        };
        // A codec that did not help is not used.
        let (codec, payload) = if payload.len() >= raw.len() {
            (Codec::None, raw.clone())
        } else {
            (codec, payload)
        };
        let mut bytes = Vec::with_capacity(HEADER + payload.len());
        bytes.extend_from_slice(&BAG_MAGIC);
        bytes.push(BAG_VERSION);
        bytes.push(codec.code());
        bytes.push(0);
        bytes.extend_from_slice(&self.dest.code().to_le_bytes());
        bytes.extend_from_slice(&self.count.to_le_bytes());
        bytes.extend_from_slice(&(raw.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&id.to_le_bytes());
        let sum = checksum(&bytes, &payload);
        bytes.extend_from_slice(&sum.to_le_bytes());
        debug_assert_eq!(bytes.len(), HEADER);
        bytes.extend_from_slice(&payload);
        let sealed = SealedBag {
            id,
            dest: self.dest,
            count: self.count,
            rays: self.rays,
            raw_bytes: raw.len() as u64,
            bytes,
        };
        self.count = 0;
        self.rays = 0;
        sealed
    }
}

/// Check and decode bag `id`: header, lengths, checksum, decompression and every record.
pub fn open_bag(bytes: &[u8], id: u64, width: u32) -> Result<(Service, Vec<Record>), BagError> {
    open_bag_reusing(bytes, id, width, &mut Spares::default())
}

/// [`open_bag`], its ray records written over `spares` (a worker's retired records).
pub fn open_bag_reusing(
    bytes: &[u8],
    id: u64,
    width: u32,
    spares: &mut Spares,
) -> Result<(Service, Vec<Record>), BagError> {
    let err = |msg: String| BagError { id, msg };
    if bytes.len() < HEADER {
        return Err(err(format!(
            "truncated: {} bytes, the header alone is {HEADER}",
            bytes.len()
        )));
    }
    if bytes[..5] != BAG_MAGIC {
        return Err(err("not a bag (bad magic)".into()));
    }
    if bytes[5] != BAG_VERSION {
        return Err(err(format!(
            "bag format version {} (this build reads {BAG_VERSION})",
            bytes[5]
        )));
    }
    let u32_at =
        |o: usize| u32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
    let u64_at = |o: usize| u64::from_le_bytes(bytes[o..o + 8].try_into().unwrap_or([0; 8]));
    let len = u32_at(20) as usize;
    if bytes.len() != HEADER + len {
        return Err(err(format!(
            "truncated or padded: {} payload bytes, the header says {len}",
            bytes.len() - HEADER
        )));
    }
    let payload = &bytes[HEADER..];
    if checksum(&bytes[..32], payload) != u64_at(32) {
        return Err(err("checksum mismatch (corrupt header or payload)".into()));
    }
    if u64_at(24) != id {
        return Err(err(format!("header names bag {:016x}", u64_at(24))));
    }
    let dest = Service::from_code(u32_at(8))
        .ok_or_else(|| err(format!("unknown destination {}", u32_at(8))))?;
    let count = u32_at(12);
    let raw_len = u32_at(16) as usize;
    if raw_len > 1 << 30 {
        return Err(err(format!("implausible size {raw_len}")));
    }
    let raw = match bytes[6] {
        0 => payload.to_vec(),
        1 => lz4_flex::decompress(payload, raw_len).map_err(|e| err(format!("lz4: {e}")))?,
        2 => zstd::bulk::decompress(payload, raw_len).map_err(|e| err(format!("zstd: {e}")))?,
        c => return Err(err(format!("unknown codec {c}"))),
    };
    if raw.len() != raw_len {
        return Err(err(format!(
            "decompressed to {} bytes, the header says {raw_len}",
            raw.len()
        )));
    }
    let mut r = Reader::open(&raw).map_err(|CodecError(m)| err(m))?;
    let mut out = Vec::with_capacity(count as usize);
    for i in 0..count {
        out.push(
            Record::decode_reusing(&mut r, width, spares)
                .map_err(|CodecError(m)| err(format!("record {i}: {m}")))?,
        );
    }
    if !r.at_end() {
        return Err(err("bytes after the last record".into()));
    }
    Ok((dest, out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distributed::records::SampleMsg;
    use glam::Vec3;

    fn bag(codec: Codec) -> SealedBag {
        let mut b = BagBuilder::new(Service::Accum, 100);
        for i in 0..500 {
            b.push(&Record::Sample(SampleMsg {
                pixel: i,
                rgb: Vec3::splat(i as f32 * 0.5),
            }));
        }
        b.seal(42, codec)
    }

    #[test]
    fn seal_and_open_with_each_codec() {
        for c in [Codec::None, Codec::Lz4, Codec::Zstd(1), Codec::Zstd(9)] {
            let s = bag(c);
            let (dest, recs) = open_bag(&s.bytes, 42, 100).unwrap();
            assert_eq!(dest, Service::Accum);
            assert_eq!(recs.len(), 500);
            assert_eq!(
                recs[7],
                Record::Sample(SampleMsg {
                    pixel: 7,
                    rgb: Vec3::splat(3.5)
                })
            );
        }
        assert!(bag(Codec::Zstd(3)).bytes.len() < bag(Codec::None).bytes.len());
    }

    #[test]
    fn corruption_is_named() {
        let s = bag(Codec::Lz4);
        for i in [0usize, 6, 9, 20, 30, HEADER + 3, s.bytes.len() - 1] {
            let mut b = s.bytes.clone();
            b[i] ^= 0x41;
            let e = open_bag(&b, 42, 100).unwrap_err();
            assert!(e.to_string().starts_with("bag 000000000000002a: "), "{e}");
        }
        let e = open_bag(&s.bytes[..s.bytes.len() - 5], 42, 100).unwrap_err();
        assert!(e.to_string().contains("truncated"), "{e}");
        assert!(open_bag(&s.bytes, 43, 100).is_err(), "wrong id");
    }
}
