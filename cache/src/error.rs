//! The cache's error type: every IO error names its path.

use std::io;
use std::path::PathBuf;

use crate::Digest;

/// What can go wrong in the cache.
#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    /// An IO operation on `path` failed.
    #[error("cannot access `{}`", path.display())]
    Io {
        /// The file or folder the operation was on.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: io::Error,
    },
    /// An object's bytes do not hash to its name; the object was removed so that it is
    /// recomputed.
    #[error(
        "corrupt object {digest} at `{}`: its content does not match its digest; it was removed and must be recomputed",
        path.display()
    )]
    Corrupt {
        /// The digest the object is stored under.
        digest: Digest,
        /// Where it was stored.
        path: PathBuf,
    },
    /// The object is not in the cache.
    #[error("object {digest} is not in the cache (`{}`)", path.display())]
    MissingObject {
        /// The digest asked for.
        digest: Digest,
        /// Where it would be stored.
        path: PathBuf,
    },
    /// `put_entry` was called before one of the entry's objects was stored.
    #[error("entry {key} names output `{port}` = {digest}, which is not in the cache; objects are written before their entry (this is a bug in pipeline)")]
    EntryBeforeObjects {
        /// The entry's key.
        key: Digest,
        /// The output port whose object is missing.
        port: String,
        /// The missing object.
        digest: Digest,
    },
    /// An entry cannot be written as it is (for example a non-finite duration).
    #[error("entry {key} cannot be stored: {reason} (this is a bug in pipeline)")]
    InvalidEntry {
        /// The entry's key.
        key: Digest,
        /// What is wrong with it.
        reason: String,
    },
    /// The cache was written by a newer version of pipeline.
    #[error(
        "the cache at `{}` has layout version {found}, but this pipeline understands only up to {supported}; upgrade pipeline or use another --cache-dir",
        path.display()
    )]
    NewerLayout {
        /// The `VERSION` file.
        path: PathBuf,
        /// The version found there.
        found: u32,
        /// The newest version this build understands.
        supported: u32,
    },
    /// A request to the remote cache failed (after the client's retries).
    #[error("remote cache `{url}`: {what}")]
    Remote {
        /// The remote's URL (`s3://bucket/prefix`).
        url: String,
        /// What was being done.
        what: String,
        /// The client's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A remote cache URL that cannot be used.
    #[error("cannot use the remote cache `{url}`: {reason}")]
    BadRemote {
        /// The URL as given.
        url: String,
        /// Why not.
        reason: String,
    },
    /// The layout version file holds something other than a version number.
    #[error("the cache layout file `{}` holds `{content}`, not a version number; is this a pipeline cache?", path.display())]
    BadLayout {
        /// The `VERSION` file.
        path: PathBuf,
        /// What it holds (cut to 80 characters).
        content: String,
    },
}

impl CacheError {
    pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(io::Error) -> CacheError {
        let path = path.into();
        move |source| CacheError::Io { path, source }
    }
}
