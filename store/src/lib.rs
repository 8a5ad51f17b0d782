//! Blob storage for rayfarm's prepared scenes.
//!
//! A prepared scene is a set of content-addressed blobs (treelets up to ~1 GiB) plus a
//! `manifest.json`. They live either in a local directory or in S3 / an S3-compatible
//! server (MinIO, ...). This crate hides the difference behind one synchronous
//! [`BlobStore`] trait so the preparer, the workers and the CLI need not care (and need
//! not run an async runtime themselves).
//!
//! * [`open_store`] picks the backend from a URL: `s3://bucket/prefix` gives an
//!   [`S3Store`], anything else a [`LocalStore`] directory.
//! * [`split_url`] turns the URL of one object (`s3://b/p/manifest.json`) into the store
//!   URL and the object name.
//! * Blobs are returned as [`AlignedBytes`] (64-byte aligned) so sections can be cast to
//!   `Pod` types without copying.

pub mod aligned;
pub mod local;
#[cfg(feature = "s3")]
pub mod s3;
#[cfg(feature = "test-server")]
pub mod testserver;

pub use aligned::AlignedBytes;
pub use local::LocalStore;
#[cfg(feature = "s3")]
pub use s3::{S3Config, S3Store, StaticCredentials};

/// Everything that can go wrong talking to a store; every variant names the blob and the
/// store location so a message alone tells the user what failed where.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The blob does not exist (a missing object or file; for S3 also a HEAD 404).
    #[error("blob '{name}' not found in {location}")]
    NotFound {
        /// The blob.
        name: String,
        /// The store (`s3://bucket/prefix` or a directory).
        location: String,
    },
    /// A local file-system error, or a blob name that is not a safe relative path.
    #[error("I/O error on blob '{name}' in {location}: {source}")]
    Io {
        /// The blob.
        name: String,
        /// The store.
        location: String,
        /// The file-system error.
        #[source]
        source: std::io::Error,
    },
    /// An S3 request failed: `msg` carries the service's error code and message or the
    /// transport error (connection refused, timeout); never credentials.
    #[error("S3 request for blob '{name}' in {location} failed: {msg}")]
    S3 {
        /// The blob.
        name: String,
        /// The store.
        location: String,
        /// The service's error code and message, or the transport error.
        msg: String,
    },
    /// A store or object URL that cannot be used (no bucket, no object name, unknown
    /// scheme).
    #[error("invalid store URL '{url}': {msg}")]
    InvalidUrl {
        /// The URL as given.
        url: String,
        /// What is wrong with it.
        msg: String,
    },
    /// An `s3://` URL given to a build without the `s3` feature (the default `rayfarm`
    /// binary renders and prepares locally; S3 is one feature away).
    #[error(
        "'{url}' is an S3 URL, but this build of rayfarm has no S3 support: rebuild with \
         the `s3` feature (`cargo build -p rayfarm --features s3`, or `--features full`)"
    )]
    S3Disabled {
        /// The URL as given.
        url: String,
    },
}

/// One synchronous interface to a place holding named blobs, so callers neither know the
/// backend nor need an async runtime. Implementations are shareable between threads.
///
/// Names are relative paths with `/` separators (`manifest.json`, `treelets/ab12.bin`);
/// empty names, absolute names and `.`/`..` components are rejected with
/// [`StoreError::Io`] of kind `InvalidInput`.
pub trait BlobStore: Send + Sync {
    /// Stores `data` under `name`, replacing any previous blob. Readers never see a
    /// partial blob: local stores write a temporary file and rename it, S3 objects appear
    /// only when the (single or multipart) upload completes.
    fn put(&self, name: &str, data: &[u8]) -> Result<(), StoreError>;
    /// Reads the whole blob into an aligned buffer.
    fn get(&self, name: &str) -> Result<AlignedBytes, StoreError>;
    /// Whether the blob exists (`Ok(false)` rather than `NotFound`).
    fn exists(&self, name: &str) -> Result<bool, StoreError>;
    /// Size of the blob in bytes without reading it.
    fn size(&self, name: &str) -> Result<u64, StoreError>;
    /// `s3://bucket/prefix` or the directory path, for messages.
    fn location(&self) -> String;
    /// Every blob in the store (its whole prefix or directory, recursively), sorted by
    /// name: what a scene directory holds, to fetch it or to tell whether it changed.
    fn list(&self) -> Result<Vec<Listed>, StoreError>;
    /// The file that holds blob `name`, for stores whose blobs are local files: a reader
    /// that keeps a blob for long maps it rather than reading a copy (`None` for remote
    /// stores, and for names that are not valid).
    fn local_path(&self, _name: &str) -> Option<std::path::PathBuf> {
        None
    }
}

/// One blob of a [`BlobStore::list`]ing.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Listed {
    /// Its name in the store (`/`-separated, relative).
    pub name: String,
    /// Its size in bytes.
    pub size: u64,
    /// What changes when its bytes do: S3's ETag (a hash of the content), or a local
    /// file's modification time in nanoseconds.
    pub tag: String,
}

/// Opens the store a URL names, so the CLI can take `--out s3://bucket/x` or `--out dir`
/// alike.
///
/// `s3://bucket[/prefix]` gives an [`S3Store`] configured from the AWS environment (see
/// [`S3Config::from_env`]); `file:///dir` or any other string without a `scheme://` gives
/// a [`LocalStore`] for that directory (created on the first `put`).
pub fn open_store(url: &str) -> Result<Box<dyn BlobStore>, StoreError> {
    match parse_store_url(url)? {
        #[cfg(feature = "s3")]
        StoreUrl::S3 { bucket, prefix } => Ok(Box::new(S3Store::new(&bucket, &prefix)?)),
        #[cfg(not(feature = "s3"))]
        StoreUrl::S3 { .. } => Err(StoreError::S3Disabled {
            url: url.to_string(),
        }),
        StoreUrl::Local(dir) => Ok(Box::new(LocalStore::new(dir))),
    }
}

#[cfg(feature = "s3")]
/// As [`open_store`], with the S3 configuration given (credentials from a Kubernetes
/// Secret, say) instead of taken from this process's environment.
pub fn open_store_with(url: &str, s3: &S3Config) -> Result<Box<dyn BlobStore>, StoreError> {
    match parse_store_url(url)? {
        StoreUrl::S3 { bucket, prefix } => {
            Ok(Box::new(S3Store::with_config(&bucket, &prefix, s3)?))
        }
        StoreUrl::Local(dir) => Ok(Box::new(LocalStore::new(dir))),
    }
}

/// Split "s3://bucket/prefix/manifest.json" or "/dir/manifest.json" into (store url, object name).
///
/// The object name is the last path segment; the store URL is everything before it
/// (`s3://bucket` when the object sits at the bucket root, `.` for a bare file name).
/// URLs that end in `/`, name no bucket, or use another scheme are [`StoreError::InvalidUrl`].
pub fn split_url(url: &str) -> Result<(String, String), StoreError> {
    let invalid = |msg: &str| StoreError::InvalidUrl {
        url: url.to_string(),
        msg: msg.to_string(),
    };
    let parsed = parse_store_url(url)?;
    if url.ends_with('/') {
        return Err(invalid("the URL ends with '/' and so names no object"));
    }
    match parsed {
        StoreUrl::S3 { bucket, prefix } => {
            if prefix.is_empty() {
                return Err(invalid("the URL names a bucket but no object in it"));
            }
            let (store, name) = match prefix.rsplit_once('/') {
                Some((dir, name)) => (format!("s3://{bucket}/{dir}"), name),
                None => (format!("s3://{bucket}"), prefix.as_str()),
            };
            Ok((store, name.to_string()))
        }
        StoreUrl::Local(path) => {
            let (dir, name) = match path.rsplit_once('/') {
                Some(("", name)) => ("/".to_string(), name),
                Some((dir, name)) => (dir.to_string(), name),
                None => (".".to_string(), path.as_str()),
            };
            if name.is_empty() || name == "." || name == ".." {
                return Err(invalid("the URL names no object"));
            }
            Ok((dir, name.to_string()))
        }
    }
}

/// A parsed store URL.
#[derive(Debug, PartialEq, Eq)]
enum StoreUrl {
    /// Bucket and key prefix (no leading or trailing `/`, may be empty).
    S3 { bucket: String, prefix: String },
    /// A directory path as given (a `file://` scheme removed).
    Local(String),
}

/// Parses a store URL without touching the network or the file system.
fn parse_store_url(url: &str) -> Result<StoreUrl, StoreError> {
    let invalid = |msg: String| StoreError::InvalidUrl {
        url: url.to_string(),
        msg,
    };
    if url.is_empty() {
        return Err(invalid("empty URL".into()));
    }
    let Some((scheme, rest)) = url.split_once("://") else {
        return Ok(StoreUrl::Local(url.to_string()));
    };
    match scheme.to_ascii_lowercase().as_str() {
        "s3" => {
            let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
            if bucket.is_empty() {
                return Err(invalid("no bucket name after 's3://'".into()));
            }
            check_bucket(bucket).map_err(invalid)?;
            let prefix = prefix.trim_matches('/');
            if !prefix.is_empty()
                && prefix
                    .split('/')
                    .any(|c| c.is_empty() || c == "." || c == "..")
            {
                return Err(invalid(
                    "the key prefix has an empty, '.' or '..' path component".into(),
                ));
            }
            Ok(StoreUrl::S3 {
                bucket: bucket.to_string(),
                prefix: prefix.to_string(),
            })
        }
        "file" => {
            if rest.is_empty() {
                return Err(invalid("no path after 'file://'".into()));
            }
            Ok(StoreUrl::Local(rest.to_string()))
        }
        other => Err(invalid(format!(
            "unsupported scheme '{other}://' (use s3://bucket/prefix or a directory path)"
        ))),
    }
}

/// Checks the S3 bucket-name rules that matter for addressing: 3 to 63 characters of
/// letters, digits, `.`, `-` and `_`, starting and ending with a letter or digit.
fn check_bucket(bucket: &str) -> Result<(), String> {
    if !(3..=63).contains(&bucket.len()) {
        return Err(format!(
            "bucket name '{bucket}' must have 3 to 63 characters"
        ));
    }
    let ok_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_');
    let edge_ok = |c: Option<char>| c.is_some_and(|c| c.is_ascii_alphanumeric());
    if !bucket.chars().all(ok_char)
        || !edge_ok(bucket.chars().next())
        || !edge_ok(bucket.chars().last())
    {
        return Err(format!(
            "bucket name '{bucket}' may only hold letters, digits, '.', '-' and '_' and must start and end with a letter or digit"
        ));
    }
    Ok(())
}

/// Rejects blob names that could escape a store's directory or prefix.
fn check_name(name: &str, location: &str) -> Result<(), StoreError> {
    let bad = name.is_empty()
        || name.starts_with('/')
        || name.contains('\\')
        || name.contains('\0')
        || name
            .split('/')
            .any(|c| c.is_empty() || c == "." || c == "..");
    if bad {
        return Err(StoreError::Io {
            name: name.to_string(),
            location: location.to_string(),
            source: std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "blob names must be non-empty relative paths without empty, '.' or '..' components",
            ),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn split(url: &str) -> (String, String) {
        split_url(url).unwrap_or_else(|e| panic!("{url}: {e}"))
    }

    fn invalid_msg(r: Result<(String, String), StoreError>) -> String {
        match r {
            Err(e @ StoreError::InvalidUrl { .. }) => e.to_string(),
            other => panic!("expected InvalidUrl, got {other:?}"),
        }
    }

    #[test]
    fn split_url_cases() {
        let s = |a: &str, b: &str| (a.to_string(), b.to_string());
        assert_eq!(
            split("s3://bucket/prefix/manifest.json"),
            s("s3://bucket/prefix", "manifest.json")
        );
        assert_eq!(
            split("s3://bucket/a/b/c/manifest.json"),
            s("s3://bucket/a/b/c", "manifest.json")
        );
        assert_eq!(split("s3://bucket/x.bin"), s("s3://bucket", "x.bin"));
        assert_eq!(split("/dir/manifest.json"), s("/dir", "manifest.json"));
        assert_eq!(split("/manifest.json"), s("/", "manifest.json"));
        assert_eq!(split("rel/dir/m.json"), s("rel/dir", "m.json"));
        assert_eq!(split("m.json"), s(".", "m.json"));
        assert_eq!(split("file:///dir/m.json"), s("/dir", "m.json"));
    }

    #[test]
    fn split_url_errors() {
        let m = invalid_msg(split_url("s3://"));
        assert!(m.contains("no bucket"), "{m}");
        assert!(m.contains("'s3://'"), "{m}");
        assert!(invalid_msg(split_url("s3:///key")).contains("no bucket"));
        assert!(invalid_msg(split_url("s3://bucket")).contains("no object"));
        assert!(invalid_msg(split_url("s3://bucket/")).contains("no object"));
        assert!(invalid_msg(split_url("s3://bucket/dir/")).contains("ends with '/'"));
        assert!(invalid_msg(split_url("/dir/")).contains("ends with '/'"));
        assert!(invalid_msg(split_url("")).contains("empty"));
        assert!(invalid_msg(split_url("s3://ab/x")).contains("3 to 63"));
        assert!(invalid_msg(split_url("s3://bad!name/x")).contains("letters"));
        assert!(invalid_msg(split_url("gs://bucket/x")).contains("unsupported scheme 'gs://'"));
        assert!(invalid_msg(split_url("s3://bucket/a//b")).contains("path component"));
        assert!(invalid_msg(split_url("dir/..")).contains("no object"));
    }

    #[test]
    fn parse_store_urls() {
        assert_eq!(
            parse_store_url("s3://bucket/prefix/").unwrap(),
            StoreUrl::S3 {
                bucket: "bucket".into(),
                prefix: "prefix".into()
            }
        );
        assert_eq!(
            parse_store_url("s3://bucket").unwrap(),
            StoreUrl::S3 {
                bucket: "bucket".into(),
                prefix: String::new()
            }
        );
        assert_eq!(
            parse_store_url("/tmp/x").unwrap(),
            StoreUrl::Local("/tmp/x".into())
        );
        assert_eq!(
            parse_store_url("file:///tmp/x").unwrap(),
            StoreUrl::Local("/tmp/x".into())
        );
        assert!(matches!(
            open_store("s3://"),
            Err(StoreError::InvalidUrl { .. })
        ));
        assert!(matches!(
            open_store("http://host/x"),
            Err(StoreError::InvalidUrl { .. })
        ));
    }

    #[test]
    fn a_local_listing_names_every_blob_relative_to_the_store() {
        let dir = std::env::temp_dir().join(format!("rayfarm-store-list-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = open_store(dir.to_str().unwrap()).unwrap();
        assert!(
            store.list().unwrap().is_empty(),
            "a store never written is empty"
        );
        store.put("scene.pbrt", b"WorldBegin").unwrap();
        store.put("geometry/a.ply", b"ply").unwrap();
        let l = store.list().unwrap();
        let names: Vec<&str> = l.iter().map(|x| x.name.as_str()).collect();
        assert_eq!(names, ["geometry/a.ply", "scene.pbrt"]);
        assert_eq!((l[0].size, l[1].size), (3, 10));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn open_store_local_location() {
        let store = open_store("/tmp/rayfarm-store-never-created").unwrap();
        assert_eq!(store.location(), "/tmp/rayfarm-store-never-created");
        assert!(!store.exists("manifest.json").unwrap());
    }

    #[test]
    fn names_are_checked() {
        for bad in ["", "/abs", "a/../b", "..", "./x", "a//b", "a/", "a\\b"] {
            match check_name(bad, "loc") {
                Err(StoreError::Io { source, name, .. }) => {
                    assert_eq!(source.kind(), std::io::ErrorKind::InvalidInput);
                    assert_eq!(name, bad);
                }
                other => panic!("{bad:?}: {other:?}"),
            }
        }
        for good in ["manifest.json", "treelets/ab12.bin", "a.b/c..d"] {
            check_name(good, "loc").unwrap();
        }
    }
}
