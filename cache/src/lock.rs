//! Cross-process file locks (advisory `flock` through `fs4`).
//!
//! Three lock files, all released by the operating system when their holder dies:
//!
//! - `tmp/.active`: every open [`Cache`](crate::Cache) (and every [`KeyLock`] it hands out)
//!   holds it SHARED. `Cache::open` first tries it EXCLUSIVE without waiting: success means no
//!   other process or `Cache` uses this folder, so every temporary file left in `tmp/` is stale
//!   (from a killed writer) and is deleted; then the lock is downgraded to shared.
//! - `locks/<key>.lock`: held EXCLUSIVE by [`KeyLock`] while one stage run computes that key, so
//!   that two processes never compute one key at the same time (the second waits, then finds
//!   the entry).
//! - `locks/gc.lock`: every `KeyLock` holds it SHARED, `gc` holds it EXCLUSIVE. Objects of a
//!   key are written under the key's lock, so `gc` never deletes an object between its
//!   `put_object` and the `put_entry` that references it, and may delete key lock files because
//!   nobody can be opening one.
//!
//! Locks are taken on separate open file descriptions, so they also exclude threads of one
//! process from each other.

use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::CacheError;

/// Exclusive right to compute one key; dropping it releases the lock.
#[derive(Debug)]
pub struct KeyLock {
    path: PathBuf,
    // Field order is drop order: the key lock goes first, then the gc guard, then the share of
    // the `.active` lock, which keeps temp-file cleaning away while this lock lives even if
    // its `Cache` was dropped.
    _key: File,
    _gc: File,
    _active: Arc<File>,
}

impl KeyLock {
    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

pub(crate) fn open_lock_file(path: &Path) -> Result<File, CacheError> {
    OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .map_err(CacheError::io(path))
}

pub(crate) fn lock_exclusive(file: &File, path: &Path) -> Result<(), CacheError> {
    fs4::FileExt::lock(file).map_err(CacheError::io(path))
}

pub(crate) fn lock_shared(file: &File, path: &Path) -> Result<(), CacheError> {
    fs4::FileExt::lock_shared(file).map_err(CacheError::io(path))
}

/// Tries an exclusive lock without waiting: `Ok(false)` when another holder has it.
pub(crate) fn try_lock_exclusive(file: &File, path: &Path) -> Result<bool, CacheError> {
    match fs4::FileExt::try_lock(file) {
        Ok(()) => Ok(true),
        Err(fs4::TryLockError::WouldBlock) => Ok(false),
        Err(fs4::TryLockError::Error(source)) => {
            Err(CacheError::Io { path: path.to_owned(), source })
        }
    }
}

/// Takes the gc guard (shared) and then the key's lock, waiting when `wait`.
pub(crate) fn lock_key(
    locks_dir: &Path,
    key_hex: &str,
    active: &Arc<File>,
    wait: bool,
) -> Result<Option<KeyLock>, CacheError> {
    let gc_path = locks_dir.join(GC_LOCK);
    let gc = open_lock_file(&gc_path)?;
    lock_shared(&gc, &gc_path)?;
    let path = locks_dir.join(format!("{key_hex}.lock"));
    let key = open_lock_file(&path)?;
    if wait {
        lock_exclusive(&key, &path)?;
    } else if !try_lock_exclusive(&key, &path)? {
        return Ok(None);
    }
    Ok(Some(KeyLock { path, _key: key, _gc: gc, _active: Arc::clone(active) }))
}

/// The gc guard's file name inside `locks/`.
pub(crate) const GC_LOCK: &str = "gc.lock";
