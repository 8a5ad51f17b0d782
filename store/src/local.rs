//! Blob store in a local directory, for single-machine runs and tests.

use std::fs::{self, File};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use super::{AlignedBytes, BlobStore, Listed, StoreError, check_name};

/// Distinguishes temporary files of concurrent `put`s in one process.
static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// A directory of blobs: blob `a/b.bin` is the file `<dir>/a/b.bin`. The directory is
/// created on the first `put`, so opening a store for output never fails.
#[derive(Debug, Clone)]
pub struct LocalStore {
    dir: PathBuf,
}

impl LocalStore {
    /// A store rooted at `dir` (not created or checked until used).
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    /// The root directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn path_of(&self, name: &str) -> Result<PathBuf, StoreError> {
        check_name(name, &self.location())?;
        Ok(self.dir.join(name))
    }

    fn io_err(&self, name: &str, source: io::Error) -> StoreError {
        if source.kind() == io::ErrorKind::NotFound {
            StoreError::NotFound {
                name: name.to_string(),
                location: self.location(),
            }
        } else {
            StoreError::Io {
                name: name.to_string(),
                location: self.location(),
                source,
            }
        }
    }
}

/// Writes `data` to a temporary file next to `path`, flushes it to disk and renames it
/// over `path`, removing the temporary file on any failure.
fn write_atomic(path: &Path, data: &[u8]) -> io::Result<()> {
    let parent = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(parent)?;
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = parent.join(format!(
        ".{file_name}.tmp-{}-{}",
        std::process::id(),
        TMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(data)?;
        f.sync_all()?;
        drop(f);
        fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

impl BlobStore for LocalStore {
    fn put(&self, name: &str, data: &[u8]) -> Result<(), StoreError> {
        let path = self.path_of(name)?;
        write_atomic(&path, data).map_err(|e| StoreError::Io {
            name: name.to_string(),
            location: self.location(),
            source: e,
        })?;
        tracing::debug!(name, bytes = data.len(), dir = %self.dir.display(), "local put");
        Ok(())
    }

    fn get(&self, name: &str) -> Result<AlignedBytes, StoreError> {
        let path = self.path_of(name)?;
        let mut f = File::open(&path).map_err(|e| self.io_err(name, e))?;
        let len = f.metadata().map_err(|e| self.io_err(name, e))?.len();
        let mut buf = usize::try_from(len)
            .ok()
            .and_then(AlignedBytes::try_with_len_zeroed)
            .ok_or_else(|| {
                self.io_err(
                    name,
                    io::Error::new(
                        io::ErrorKind::OutOfMemory,
                        format!("cannot allocate {len} bytes for the blob"),
                    ),
                )
            })?;
        f.read_exact(buf.as_mut_slice())
            .map_err(|e| self.io_err(name, e))?;
        Ok(buf)
    }

    fn exists(&self, name: &str) -> Result<bool, StoreError> {
        let path = self.path_of(name)?;
        match fs::metadata(&path) {
            Ok(m) => Ok(m.is_file()),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(false),
            Err(e) => Err(self.io_err(name, e)),
        }
    }

    fn size(&self, name: &str) -> Result<u64, StoreError> {
        let path = self.path_of(name)?;
        let m = fs::metadata(&path).map_err(|e| self.io_err(name, e))?;
        if !m.is_file() {
            return Err(self.io_err(
                name,
                io::Error::new(io::ErrorKind::InvalidInput, "not a regular file"),
            ));
        }
        Ok(m.len())
    }

    fn location(&self) -> String {
        self.dir.display().to_string()
    }

    fn local_path(&self, name: &str) -> Option<PathBuf> {
        self.path_of(name).ok()
    }

    fn list(&self) -> Result<Vec<Listed>, StoreError> {
        let mut out = Vec::new();
        let mut dirs = vec![self.dir.clone()];
        while let Some(d) = dirs.pop() {
            let entries = match fs::read_dir(&d) {
                Ok(e) => e,
                Err(e) if e.kind() == io::ErrorKind::NotFound && d == self.dir => break,
                Err(e) => return Err(self.io_err(&d.display().to_string(), e)),
            };
            for e in entries {
                let e = e.map_err(|e| self.io_err(&d.display().to_string(), e))?;
                let path = e.path();
                let m = e
                    .metadata()
                    .map_err(|err| self.io_err(&path.display().to_string(), err))?;
                if m.is_dir() {
                    dirs.push(path);
                    continue;
                }
                if !m.is_file() {
                    continue;
                }
                let Ok(rel) = path.strip_prefix(&self.dir) else {
                    continue;
                };
                let name = rel
                    .components()
                    .map(|c| c.as_os_str().to_string_lossy())
                    .collect::<Vec<_>>()
                    .join("/");
                // Temporary files of a `put` in progress are not blobs yet.
                if name.contains(".tmp-") {
                    continue;
                }
                let mtime = m
                    .modified()
                    .ok()
                    .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                    .map_or(0, |d| d.as_nanos());
                out.push(Listed {
                    name,
                    size: m.len(),
                    tag: mtime.to_string(),
                });
            }
        }
        out.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh empty directory under the system temp dir (cleared at the start of each run).
    fn temp_dir(tag: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("rayfarm-store-local-{tag}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        dir
    }

    fn pattern(len: usize, seed: u32) -> Vec<u8> {
        let mut x = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        (0..len)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                x as u8
            })
            .collect()
    }

    #[test]
    fn round_trips_empty_small_and_large() {
        let dir = temp_dir("rt");
        let store = LocalStore::new(dir.join("not/yet/created"));
        for (name, len) in [
            ("empty.bin", 0usize),
            ("small.json", 17),
            ("treelets/big.bin", 100 * 1024 * 1024 + 333),
        ] {
            let data = pattern(len, len as u32);
            store.put(name, &data).unwrap();
            assert!(store.exists(name).unwrap());
            assert_eq!(store.size(name).unwrap(), len as u64);
            let got = store.get(name).unwrap();
            assert_eq!(got.len(), len);
            assert!((got.as_slice().as_ptr() as usize).is_multiple_of(64));
            assert!(got.as_slice() == data.as_slice(), "{name}");
        }
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn put_replaces_and_leaves_no_temporaries() {
        let dir = temp_dir("replace");
        let store = LocalStore::new(&dir);
        store.put("m.json", b"first version, longer").unwrap();
        store.put("m.json", b"second").unwrap();
        assert_eq!(store.get("m.json").unwrap().as_slice(), b"second");
        let names: Vec<String> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["m.json".to_string()]);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn missing_blob_is_not_found_with_name_and_location() {
        let dir = temp_dir("missing");
        let store = LocalStore::new(&dir);
        assert!(!store.exists("nope.bin").unwrap());
        let loc = dir.display().to_string();
        for err in [
            store.get("nope.bin").unwrap_err(),
            store.size("nope.bin").unwrap_err(),
        ] {
            assert!(
                matches!(&err, StoreError::NotFound { name, location } if name == "nope.bin" && *location == loc),
                "{err:?}"
            );
            assert_eq!(
                err.to_string(),
                format!("blob 'nope.bin' not found in {loc}")
            );
        }
    }

    #[test]
    fn unsafe_names_are_rejected_before_touching_disk() {
        let dir = temp_dir("names");
        let store = LocalStore::new(&dir);
        let err = store.put("../escape.bin", b"x").unwrap_err();
        assert!(
            matches!(&err, StoreError::Io { source, .. } if source.kind() == io::ErrorKind::InvalidInput),
            "{err:?}"
        );
        assert!(!dir.exists());
        assert!(store.get("/etc/passwd").is_err());
    }

    #[test]
    fn a_directory_is_not_a_blob() {
        let dir = temp_dir("dirblob");
        let store = LocalStore::new(&dir);
        store.put("sub/x.bin", b"abc").unwrap();
        assert!(!store.exists("sub").unwrap());
        assert!(matches!(store.size("sub"), Err(StoreError::Io { .. })));
        assert!(matches!(store.get("sub"), Err(StoreError::Io { .. })));
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn put_into_unwritable_place_is_an_io_error() {
        let dir = temp_dir("unwritable");
        fs::create_dir_all(&dir).unwrap();
        // A regular file where the store directory should be.
        let file = dir.join("file");
        fs::write(&file, b"x").unwrap();
        let store = LocalStore::new(&file);
        let err = store.put("a.bin", b"data").unwrap_err();
        assert!(
            matches!(&err, StoreError::Io { name, .. } if name == "a.bin"),
            "{err:?}"
        );
        assert!(err.to_string().contains(&file.display().to_string()));
        fs::remove_dir_all(&dir).unwrap();
    }
}
