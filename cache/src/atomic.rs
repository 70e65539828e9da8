//! Atomic file writes: a temporary file in the cache's `tmp/`, written, flushed to disk, renamed
//! over its destination, and the destination's folder flushed, so that a reader sees either no
//! file or the whole file, also after a crash or power loss.

use std::fs::{self, File};
use std::io::Write;
use std::path::Path;

use crate::CacheError;

/// Writes `bytes` to `dest` atomically, using `tmp_dir` (on the same file system) for the
/// temporary file. A failed write leaves no temporary file behind (a killed one leaves it for
/// the next exclusive `Cache::open`).
pub(crate) fn write_atomic(tmp_dir: &Path, dest: &Path, bytes: &[u8]) -> Result<(), CacheError> {
    let mut tmp = tempfile::Builder::new()
        .prefix("w-")
        .tempfile_in(tmp_dir)
        .map_err(CacheError::io(tmp_dir))?;
    let tmp_path = tmp.path().to_owned();
    tmp.write_all(bytes).map_err(CacheError::io(&tmp_path))?;
    persist(tmp, dest)
}

/// The second half of [`write_atomic`] for a temporary file in `tmp/` that is already
/// written: flushes it to disk, renames it over `dest` and flushes the folder(s).
pub(crate) fn persist(tmp: tempfile::NamedTempFile, dest: &Path) -> Result<(), CacheError> {
    let parent = dest.parent().expect("cache paths always have a parent folder");
    let created = ensure_dir(parent)?;
    tmp.as_file().sync_all().map_err(CacheError::io(tmp.path()))?;
    tmp.persist(dest).map_err(|e| CacheError::Io { path: dest.to_owned(), source: e.error })?;
    sync_dir(parent)?;
    if created {
        if let Some(grandparent) = parent.parent() {
            sync_dir(grandparent)?;
        }
    }
    Ok(())
}

/// Creates `dir` (and its parents) when missing; says whether it had to.
pub(crate) fn ensure_dir(dir: &Path) -> Result<bool, CacheError> {
    if dir.is_dir() {
        return Ok(false);
    }
    fs::create_dir_all(dir).map_err(CacheError::io(dir))?;
    Ok(true)
}

/// Flushes a folder's entries (the names of renamed files) to disk.
pub(crate) fn sync_dir(dir: &Path) -> Result<(), CacheError> {
    #[cfg(unix)]
    {
        File::open(dir).and_then(|d| d.sync_all()).map_err(CacheError::io(dir))
    }
    #[cfg(not(unix))]
    {
        // Folders cannot be opened as files here; renames are durable on NTFS's journal.
        let _ = dir;
        Ok(())
    }
}

/// Removes a file; a file already gone counts as removed.
pub(crate) fn remove_file(path: &Path) -> Result<(), CacheError> {
    match fs::remove_file(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(source) => Err(CacheError::Io { path: path.to_owned(), source }),
    }
}
