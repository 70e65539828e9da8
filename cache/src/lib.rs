//! A crash-safe, content-addressed store of bytes and run entries, shared by processes.
//!
//! The cache stores *objects* (byte strings, named by the blake3 digest of their content) and
//! *entries* (what one stage run produced, named by the engine's key). It knows nothing of YAML,
//! Arrow or stages: the engine decides what the bytes and keys mean.
//!
//! # Layout on disk
//!
//! ```text
//! <root>/VERSION                 layout version ("1"); a newer one is refused
//! <root>/objects/ab/cdef…        object ab cdef… (64 hex characters, sharded by the first two)
//! <root>/entries/ab/cdef….json   entry under key ab cdef… (JSON of `Entry`)
//! <root>/refs/r<escaped name>    a named pointer: one key in hex
//! <root>/locks/<key>.lock        per-key compute locks; locks/gc.lock guards gc
//! <root>/partial/<key>.state     what an unfinished run of a key saved to resume from: the
//!                                payload's digest in hex, a newline, the payload
//! <root>/tmp/                    temporary files of writes in progress; tmp/.active lock
//! ```
//!
//! # Write protocol
//!
//! Every file is written to a fresh temporary file in `tmp/` (the same file system), flushed
//! (`fsync`), renamed over its destination, and its folder flushed. A reader therefore sees a
//! whole file or none, whenever a writer is killed. An entry is written only after all its
//! objects (`put_entry` checks that they exist), so an entry never points at nothing unless
//! someone deletes objects behind the cache's back. Objects are verified when read: a corrupt
//! one is removed and reported as [`CacheError::Corrupt`], so that the engine recomputes it.
//!
//! # Locking and stale temporary files
//!
//! See [`lock`](KeyLock) for the three lock files. Temporary files of a killed writer stay in
//! `tmp/` until a `Cache::open` finds nobody else using the cache (it gets the `tmp/.active`
//! lock exclusively) and deletes them all; while any other `Cache` is open, nothing in `tmp/` is
//! touched, so an in-flight write of another process is never removed. This is safer than
//! naming temporary files by process id (ids are reused, and a cache may be shared through a
//! folder that several machines see).
//!
//! # Invariants
//!
//! - Objects are immutable: the bytes at `objects/ab/cdef…` always hash to `abcdef…`, or the
//!   file is detected as corrupt on read and by `verify`.
//! - An entry is written after every object it names.
//! - Writers of a key's objects and of its partial state hold the key's lock; `gc` excludes
//!   them all.
//! - No caller outside this crate builds a path into the folder: the engine goes through
//!   [`Store`], which a remote object store implements too.
//! - A partial state is only a shortcut: the engine removes it when the key's entry is written,
//!   and a damaged one reads as absent (the run then starts over).

mod atomic;
mod digest;
mod entry;
mod error;
mod lock;
mod maintain;
mod refs;
mod remote;
mod store;
mod stream;

use std::fs::{self, File};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;

pub use digest::{digest_bytes, Digest, ParseDigestError};
pub use entry::Entry;
pub use error::CacheError;
pub use lock::KeyLock;
pub use maintain::{GcReport, VerifyReport};
pub use remote::{Layered, Listed, Remote, RemoteGcReport, RemoteLease, MULTIPART_ABOVE};
pub use store::{Lease, Store};
pub use stream::ObjectWriter;

/// The newest layout version this build reads and writes.
pub const LAYOUT_VERSION: u32 = 1;

/// An open cache folder. Cheap to share between threads (`&Cache` is enough for everything);
/// a clone shares the same lock on `tmp/.active`.
#[derive(Clone, Debug)]
pub struct Cache {
    root: PathBuf,
    /// The shared lock on `tmp/.active`, held for as long as this cache (or a key lock) lives.
    active: Arc<File>,
}

impl Cache {
    /// Opens the cache at `root`, creating it when missing and deleting stale temporary files
    /// when no other process uses it.
    pub fn open(root: &Path) -> Result<Cache, CacheError> {
        let root = root.to_owned();
        atomic::ensure_dir(&root)?;
        // Refuse a newer layout before touching anything in it.
        let fresh = check_layout(&root)?;
        for sub in ["objects", "entries", "refs", "locks", "tmp", "partial"] {
            atomic::ensure_dir(&root.join(sub))?;
        }
        let tmp = root.join("tmp");
        let active_path = tmp.join(".active");
        let active = lock::open_lock_file(&active_path)?;
        if lock::try_lock_exclusive(&active, &active_path)? {
            clean_tmp(&tmp)?;
        }
        // Converts an exclusive lock to shared, or waits for one: another `open` may hold the
        // lock exclusively for the short time it cleans.
        lock::lock_shared(&active, &active_path)?;
        // Written only under the shared lock: a concurrent `open` that cleans `tmp/` would
        // otherwise delete this temporary file before its rename.
        if fresh {
            let version = format!("{LAYOUT_VERSION}\n");
            atomic::write_atomic(&tmp, &root.join("VERSION"), version.as_bytes())?;
        }
        Ok(Cache { root, active: Arc::new(active) })
    }

    /// The cache folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Stores `bytes` and returns their digest; storing bytes already present does nothing.
    pub fn put_object(&self, bytes: &[u8]) -> Result<Digest, CacheError> {
        let digest = digest_bytes(bytes);
        let path = self.object_path(&digest);
        // An object of the right length is the object (a flipped byte is caught on read).
        if fs::metadata(&path).is_ok_and(|m| m.is_file() && m.len() == bytes.len() as u64) {
            return Ok(digest);
        }
        atomic::write_atomic(&self.tmp_dir(), &path, bytes)?;
        Ok(digest)
    }

    /// Reads an object and checks its digest. A corrupt object is removed and reported as
    /// [`CacheError::Corrupt`]; an absent one as [`CacheError::MissingObject`].
    pub fn get_object(&self, d: &Digest) -> Result<Vec<u8>, CacheError> {
        let path = self.object_path(d);
        let mut file = match File::open(&path) {
            Ok(file) => file,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(CacheError::MissingObject { digest: *d, path });
            }
            Err(source) => return Err(CacheError::Io { path, source }),
        };
        let mut bytes = Vec::new();
        if let Ok(meta) = file.metadata() {
            bytes.reserve_exact(meta.len() as usize);
        }
        file.read_to_end(&mut bytes).map_err(CacheError::io(&path))?;
        if digest_bytes(&bytes) != *d {
            remove_if_same_file(&file, &path)?;
            return Err(CacheError::Corrupt { digest: *d, path });
        }
        Ok(bytes)
    }

    /// Whether an object is stored (its content is checked only when read).
    pub fn has_object(&self, d: &Digest) -> bool {
        fs::metadata(self.object_path(d)).is_ok_and(|m| m.is_file())
    }

    /// The size in bytes of a stored object, without reading it (`None` when it is absent).
    pub fn object_size(&self, d: &Digest) -> Option<u64> {
        fs::metadata(self.object_path(d)).ok().filter(|m| m.is_file()).map(|m| m.len())
    }

    /// Where an object is stored: `objects/ab/cdef…`.
    pub(crate) fn object_path(&self, d: &Digest) -> PathBuf {
        let hex = d.to_hex();
        self.root.join("objects").join(&hex[..2]).join(&hex[2..])
    }

    /// Where an entry is stored: `entries/ab/cdef….json`.
    pub(crate) fn entry_path(&self, key: &Digest) -> PathBuf {
        let hex = key.to_hex();
        self.root.join("entries").join(&hex[..2]).join(format!("{}.json", &hex[2..]))
    }

    /// The entry stored under `key`. A damaged (truncated, unparsable) entry counts as absent;
    /// `verify` reports it.
    pub fn get_entry(&self, key: &Digest) -> Result<Option<Entry>, CacheError> {
        let path = self.entry_path(key);
        match fs::read(&path) {
            Ok(bytes) => Ok(serde_json::from_slice(&bytes).ok()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(source) => Err(CacheError::Io { path, source }),
        }
    }

    /// Whether an entry file exists under `key` but does not parse (truncated or damaged);
    /// [`get_entry`](Self::get_entry) reads such an entry as absent.
    pub fn entry_is_damaged(&self, key: &Digest) -> Result<bool, CacheError> {
        Ok(self.damaged_entry(key)?.is_some())
    }

    /// Where the entry under `key` lies when it exists but does not parse, for messages that
    /// name it; `None` when it is absent or sound.
    pub fn damaged_entry(&self, key: &Digest) -> Result<Option<PathBuf>, CacheError> {
        let path = self.entry_path(key);
        match fs::read(&path) {
            Ok(bytes) => Ok(serde_json::from_slice::<Entry>(&bytes).is_err().then_some(path)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(source) => Err(CacheError::Io { path, source }),
        }
    }

    /// Whether every output object of `entry` is stored.
    pub fn has_outputs(&self, entry: &Entry) -> bool {
        entry.outputs.values().all(|d| self.has_object(d))
    }

    /// Stores `entry` under `key`, replacing any older one. Every object the entry names must
    /// already be stored.
    pub fn put_entry(&self, key: &Digest, e: &Entry) -> Result<(), CacheError> {
        if !e.seconds.is_finite() {
            return Err(CacheError::InvalidEntry {
                key: *key,
                reason: format!("its duration is {} seconds", e.seconds),
            });
        }
        for (port, digest) in &e.outputs {
            if !self.has_object(digest) {
                return Err(CacheError::EntryBeforeObjects {
                    key: *key,
                    port: port.clone(),
                    digest: *digest,
                });
            }
        }
        let bytes = serde_json::to_vec_pretty(e)
            .map_err(|err| CacheError::InvalidEntry { key: *key, reason: err.to_string() })?;
        atomic::write_atomic(&self.tmp_dir(), &self.entry_path(key), &bytes)
    }

    /// Where the partial state of `key` is stored: `partial/<key>.state`.
    pub(crate) fn partial_path(&self, key: &Digest) -> PathBuf {
        self.root.join("partial").join(format!("{key}.state"))
    }

    /// The state an unfinished run of `key` saved with [`put_partial`](Self::put_partial), if
    /// any. A damaged one (truncated, or its digest does not match) is removed and reads as
    /// absent. Call it while holding the key's lock.
    pub fn get_partial(&self, key: &Digest) -> Result<Option<Vec<u8>>, CacheError> {
        let path = self.partial_path(key);
        let mut bytes = match fs::read(&path) {
            Ok(bytes) => bytes,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(CacheError::Io { path, source }),
        };
        match partial_payload(&bytes) {
            Some(start) => {
                // In place: a training state is hundreds of megabytes.
                bytes.drain(..start);
                Ok(Some(bytes))
            }
            None => {
                atomic::remove_file(&path)?;
                Ok(None)
            }
        }
    }

    /// The key of a file in `partial/`, when its name is `<key>.state`.
    pub(crate) fn partial_key(path: &Path) -> Option<Digest> {
        let name = path.file_name()?.to_str()?;
        name.strip_suffix(".state")?.parse().ok()
    }

    /// Replaces the partial state of `key` (atomically, like every write). Call it while
    /// holding the key's lock.
    pub fn put_partial(&self, key: &Digest, state: &[u8]) -> Result<(), CacheError> {
        let mut bytes = format!("{}\n", digest_bytes(state)).into_bytes();
        bytes.extend_from_slice(state);
        atomic::write_atomic(&self.tmp_dir(), &self.partial_path(key), &bytes)
    }

    /// Whether an unfinished run of `key` left a partial state (its content is checked only
    /// when read).
    pub fn has_partial(&self, key: &Digest) -> bool {
        self.partial_path(key).is_file()
    }

    /// Removes the partial state of `key`, if there is one.
    pub fn remove_partial(&self, key: &Digest) -> Result<(), CacheError> {
        atomic::remove_file(&self.partial_path(key))
    }

    /// Waits until this process holds the key exclusively (against other processes and other
    /// threads). Dropping the lock releases it; so does the holder's death.
    pub fn lock_key(&self, key: &Digest) -> Result<KeyLock, CacheError> {
        let lock = lock::lock_key(&self.locks_dir(), &key.to_hex(), &self.active, true)?;
        Ok(lock.expect("a blocking lock always returns a lock"))
    }

    /// Like [`lock_key`](Self::lock_key) without waiting: `None` when someone else holds it.
    pub fn try_lock_key(&self, key: &Digest) -> Result<Option<KeyLock>, CacheError> {
        lock::lock_key(&self.locks_dir(), &key.to_hex(), &self.active, false)
    }

    /// The key a named ref points at, if any. A damaged ref counts as absent.
    pub fn get_ref(&self, name: &str) -> Result<Option<Digest>, CacheError> {
        let path = self.ref_path(name);
        match fs::read_to_string(&path) {
            Ok(text) => Ok(text.trim().parse().ok()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(source) => Err(CacheError::Io { path, source }),
        }
    }

    /// Points the named ref at `key`. A ref that already points there is left alone, so a no-op
    /// run writes nothing.
    pub fn put_ref(&self, name: &str, key: &Digest) -> Result<(), CacheError> {
        if self.get_ref(name)? == Some(*key) {
            return Ok(());
        }
        let text = format!("{key}\n");
        atomic::write_atomic(&self.tmp_dir(), &self.ref_path(name), text.as_bytes())
    }

    /// Where a named ref is stored.
    pub(crate) fn ref_path(&self, name: &str) -> PathBuf {
        self.root.join("refs").join(refs::escape(name))
    }

    /// Every readable entry with its key, sorted by key (damaged entries are left out; `verify`
    /// reports them).
    pub fn entries(&self) -> Result<Vec<(Digest, Entry)>, CacheError> {
        let mut out = Vec::new();
        for (key, path) in maintain::entry_files(&self.root.join("entries"))?.keyed {
            match fs::read(&path) {
                Ok(bytes) => {
                    if let Ok(entry) = serde_json::from_slice(&bytes) {
                        out.push((key, entry));
                    }
                }
                // Removed by a concurrent gc since the folder was listed.
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(source) => return Err(CacheError::Io { path, source }),
            }
        }
        Ok(out)
    }

    /// Rehashes every object and checks every entry; see [`VerifyReport`].
    pub fn verify(&self) -> Result<VerifyReport, CacheError> {
        maintain::verify(self)
    }

    /// Deletes the entries whose keys are not in `keep`, then every object that no kept entry
    /// names, and refs pointing at deleted entries. Waits for running key locks to be released.
    /// With `dry_run`, only reports what it would delete.
    pub fn gc(
        &self,
        keep: &std::collections::BTreeSet<Digest>,
        dry_run: bool,
    ) -> Result<GcReport, CacheError> {
        maintain::gc(self, keep, dry_run)
    }

    fn tmp_dir(&self) -> PathBuf {
        self.root.join("tmp")
    }

    fn locks_dir(&self) -> PathBuf {
        self.root.join("locks")
    }
}

/// Reads `VERSION`; refuses newer or unreadable layouts. `Ok(true)` when there is none yet.
fn check_layout(root: &Path) -> Result<bool, CacheError> {
    let path = root.join("VERSION");
    match fs::read_to_string(&path) {
        Ok(text) => {
            let found: u32 = text.trim().parse().map_err(|_| CacheError::BadLayout {
                path: path.clone(),
                content: text.trim().chars().take(80).collect(),
            })?;
            if found > LAYOUT_VERSION {
                return Err(CacheError::NewerLayout { path, found, supported: LAYOUT_VERSION });
            }
            Ok(false)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(true),
        Err(source) => Err(CacheError::Io { path, source }),
    }
}

/// Deletes everything in `tmp/` but the `.active` lock file. Called only while holding that
/// lock exclusively, so no writer is active.
fn clean_tmp(tmp: &Path) -> Result<(), CacheError> {
    for item in fs::read_dir(tmp).map_err(CacheError::io(tmp))? {
        let item = item.map_err(CacheError::io(tmp))?;
        if item.file_name() == ".active" {
            continue;
        }
        let path = item.path();
        if item.file_type().map_err(CacheError::io(&path))?.is_dir() {
            fs::remove_dir_all(&path).map_err(CacheError::io(&path))?;
        } else {
            atomic::remove_file(&path)?;
        }
    }
    Ok(())
}

/// Removes the corrupt object at `path`, unless a writer replaced it since `file` was opened.
fn remove_if_same_file(file: &File, path: &Path) -> Result<(), CacheError> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        let (Ok(opened), Ok(now)) = (file.metadata(), fs::metadata(path)) else {
            return Ok(());
        };
        if (opened.dev(), opened.ino()) != (now.dev(), now.ino()) {
            return Ok(());
        }
    }
    #[cfg(not(unix))]
    let _ = file;
    atomic::remove_file(path)
}

/// Where the state inside a stored partial-state file starts (after its digest line), when the
/// file is intact: the line parses as a digest and the rest hashes to it.
pub(crate) fn partial_payload(file: &[u8]) -> Option<usize> {
    let n = file.iter().position(|&b| b == b'\n')?;
    let digest: Digest = std::str::from_utf8(&file[..n]).ok()?.parse().ok()?;
    (digest_bytes(&file[n + 1..]) == digest).then_some(n + 1)
}
