//! `verify` (rehash everything, check every entry and partial state) and `gc` (delete what no kept entry needs).

use std::collections::BTreeSet;
use std::fs::{self, File};
use std::io::Read;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

use crate::{atomic, lock, Cache, CacheError, Digest, Entry};

/// What `verify` found. Corrupt objects are removed (as a read would remove them), so that the
/// next run recomputes them; nothing else is changed.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct VerifyReport {
    /// Objects rehashed.
    pub objects: usize,
    /// Their total size in bytes.
    pub bytes: u64,
    /// Entries that parsed.
    pub entries: usize,
    /// Objects whose bytes do not hash to their name (now removed).
    pub corrupt: Vec<CorruptObject>,
    /// Entry files that do not parse (truncated or damaged); they count as absent.
    pub unparsable: Vec<PathBuf>,
    /// Outputs that entries name but that were not stored when `verify` started.
    pub missing: Vec<MissingOutput>,
    /// Intact partial states (what interrupted runs saved to resume from).
    pub partials: usize,
    /// Partial states that are truncated or do not hash to their digest line. Left in place:
    /// the next run of their key ignores and removes them, and starts over.
    pub damaged_partials: Vec<PathBuf>,
    /// Files in `objects/`, `entries/` or `partial/` whose names the layout does not explain.
    pub stray: Vec<PathBuf>,
    /// Files in `tmp/`: writes in progress, or leftovers of killed writers that the next
    /// exclusive open deletes. Not a defect.
    pub temp_files: usize,
}

/// An object whose bytes do not hash to its name.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CorruptObject {
    /// The name it was stored under.
    pub digest: Digest,
    /// Where.
    pub path: PathBuf,
}

/// An entry output whose object is not stored.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct MissingOutput {
    /// The entry's key.
    pub key: Digest,
    /// The output port.
    pub port: String,
    /// The missing object.
    pub digest: Digest,
}

impl VerifyReport {
    /// No corrupt objects, damaged entries or partial states, missing outputs or stray files.
    pub fn is_clean(&self) -> bool {
        self.corrupt.is_empty()
            && self.unparsable.is_empty()
            && self.damaged_partials.is_empty()
            && self.missing.is_empty()
            && self.stray.is_empty()
    }
}

/// What `gc` deleted (or, with `dry_run`, would delete).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct GcReport {
    /// Whether nothing was actually deleted.
    pub dry_run: bool,
    /// Entries kept.
    pub entries_kept: usize,
    /// Entries deleted (including damaged ones).
    pub entries_removed: usize,
    /// Objects kept.
    pub objects_kept: usize,
    /// Objects deleted.
    pub objects_removed: usize,
    /// Refs deleted because they pointed at a deleted or absent entry.
    pub refs_removed: usize,
    /// Partial states deleted because their keys are not kept.
    pub partials_removed: usize,
    /// Bytes of the deleted entries, objects and partial states.
    pub bytes_freed: u64,
}

/// The files of a sharded folder (`objects/` or `entries/`).
pub(crate) struct ShardedFiles {
    /// Files whose names are digests.
    pub keyed: Vec<(Digest, PathBuf)>,
    /// Everything else.
    pub stray: Vec<PathBuf>,
}

pub(crate) fn object_files(dir: &Path) -> Result<ShardedFiles, CacheError> {
    sharded_files(dir, "")
}

pub(crate) fn entry_files(dir: &Path) -> Result<ShardedFiles, CacheError> {
    sharded_files(dir, ".json")
}

/// Lists `dir/ab/cdef…{suffix}`, sorted by digest.
fn sharded_files(dir: &Path, suffix: &str) -> Result<ShardedFiles, CacheError> {
    let mut files = ShardedFiles { keyed: Vec::new(), stray: Vec::new() };
    for shard in read_dir_sorted(dir)? {
        let shard_name = shard.file_name().and_then(|n| n.to_str()).unwrap_or("").to_owned();
        let is_shard = shard_name.len() == 2
            && shard_name.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'));
        if !is_shard || !shard.is_dir() {
            files.stray.push(shard);
            continue;
        }
        for file in read_dir_sorted(&shard)? {
            let name = file.file_name().and_then(|n| n.to_str()).unwrap_or("");
            let digest = name
                .strip_suffix(suffix)
                .and_then(|rest| format!("{shard_name}{rest}").parse::<Digest>().ok());
            match digest {
                Some(digest) if file.is_file() => files.keyed.push((digest, file)),
                _ => files.stray.push(file),
            }
        }
    }
    files.keyed.sort();
    Ok(files)
}

fn read_dir_sorted(dir: &Path) -> Result<Vec<PathBuf>, CacheError> {
    let mut out = Vec::new();
    let items = match fs::read_dir(dir) {
        Ok(items) => items,
        // A shard removed since its parent was listed.
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(source) => return Err(CacheError::Io { path: dir.to_owned(), source }),
    };
    for item in items {
        out.push(item.map_err(CacheError::io(dir))?.path());
    }
    out.sort();
    Ok(out)
}

/// Hashes a file in chunks, with rayon inside large chunks. `None` when it vanished meanwhile.
fn hash_file(path: &Path) -> Result<Option<(Digest, u64)>, CacheError> {
    const CHUNK: usize = 8 << 20;
    let mut file = match File::open(path) {
        Ok(file) => file,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => return Err(CacheError::Io { path: path.to_owned(), source }),
    };
    let len = file.metadata().map_err(CacheError::io(path))?.len();
    let mut buf = vec![0u8; (len as usize).clamp(1, CHUNK)];
    let mut hasher = blake3::Hasher::new();
    let mut total = 0u64;
    loop {
        let n = file.read(&mut buf).map_err(CacheError::io(path))?;
        if n == 0 {
            break;
        }
        if n >= 128 * 1024 {
            hasher.update_rayon(&buf[..n]);
        } else {
            hasher.update(&buf[..n]);
        }
        total += n as u64;
    }
    Ok(Some((Digest::from(hasher.finalize()), total)))
}

pub(crate) fn verify(cache: &Cache) -> Result<VerifyReport, CacheError> {
    let root = cache.root();
    let objects = object_files(&root.join("objects"))?;
    let entries = entry_files(&root.join("entries"))?;
    let mut report = VerifyReport::default();
    report.stray.extend(objects.stray);
    report.stray.extend(entries.stray);

    let present: BTreeSet<Digest> = objects.keyed.iter().map(|(d, _)| *d).collect();
    let hashed: Vec<Option<(Digest, PathBuf, Digest, u64)>> = objects
        .keyed
        .into_par_iter()
        .map(|(name, path)| Ok(hash_file(&path)?.map(|(actual, len)| (name, path, actual, len))))
        .collect::<Result<_, CacheError>>()?;
    for (name, path, actual, len) in hashed.into_iter().flatten() {
        report.objects += 1;
        report.bytes += len;
        if actual != name {
            atomic::remove_file(&path)?;
            report.corrupt.push(CorruptObject { digest: name, path });
        }
    }

    for (key, path) in entries.keyed {
        let bytes = match fs::read(&path) {
            Ok(bytes) => bytes,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(source) => return Err(CacheError::Io { path, source }),
        };
        let Ok(entry) = serde_json::from_slice::<Entry>(&bytes) else {
            report.unparsable.push(path);
            continue;
        };
        report.entries += 1;
        for (port, digest) in entry.outputs {
            if !present.contains(&digest) {
                report.missing.push(MissingOutput { key, port, digest });
            }
        }
    }

    // One at a time: a training state can be hundreds of megabytes.
    for path in read_dir_sorted(&root.join("partial"))? {
        if Cache::partial_key(&path).is_none() {
            report.stray.push(path);
            continue;
        }
        let bytes = match fs::read(&path) {
            Ok(bytes) => bytes,
            // Removed since listed: its run finished.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(source) => return Err(CacheError::Io { path, source }),
        };
        match crate::partial_payload(&bytes) {
            Some(_) => report.partials += 1,
            None => report.damaged_partials.push(path),
        }
    }

    let tmp = root.join("tmp");
    report.temp_files = read_dir_sorted(&tmp)?
        .iter()
        .filter(|p| p.file_name().is_some_and(|n| n != ".active"))
        .count();
    Ok(report)
}

pub(crate) fn gc(
    cache: &Cache,
    keep: &BTreeSet<Digest>,
    dry_run: bool,
) -> Result<GcReport, CacheError> {
    let root = cache.root();
    let locks_dir = root.join("locks");
    // Excludes every key lock holder, and with them every writer between `put_object` and
    // `put_entry`. A dry run changes nothing and need not wait.
    let gc_path = locks_dir.join(lock::GC_LOCK);
    let guard = lock::open_lock_file(&gc_path)?;
    if !dry_run {
        lock::lock_exclusive(&guard, &gc_path)?;
    }
    let mut report = GcReport { dry_run, ..GcReport::default() };
    let delete = |path: &Path, report: &mut GcReport| -> Result<(), CacheError> {
        if let Ok(meta) = fs::metadata(path) {
            report.bytes_freed += meta.len();
        }
        if !dry_run {
            atomic::remove_file(path)?;
        }
        Ok(())
    };

    let mut live = BTreeSet::new();
    let mut kept_keys = BTreeSet::new();
    for (key, path) in entry_files(&root.join("entries"))?.keyed {
        let entry = if keep.contains(&key) {
            fs::read(&path).ok().and_then(|bytes| serde_json::from_slice::<Entry>(&bytes).ok())
        } else {
            None
        };
        match entry {
            Some(entry) => {
                report.entries_kept += 1;
                kept_keys.insert(key);
                live.extend(entry.outputs.into_values());
            }
            None => {
                report.entries_removed += 1;
                delete(&path, &mut report)?;
            }
        }
    }

    for (digest, path) in object_files(&root.join("objects"))?.keyed {
        if live.contains(&digest) {
            report.objects_kept += 1;
        } else {
            report.objects_removed += 1;
            delete(&path, &mut report)?;
        }
    }

    for path in read_dir_sorted(&root.join("refs"))? {
        let target = fs::read_to_string(&path).ok().and_then(|t| t.trim().parse::<Digest>().ok());
        if !target.is_some_and(|key| kept_keys.contains(&key)) {
            report.refs_removed += 1;
            if !dry_run {
                atomic::remove_file(&path)?;
            }
        }
    }

    for path in read_dir_sorted(&root.join("partial"))? {
        if !Cache::partial_key(&path).is_some_and(|key| keep.contains(&key)) {
            report.partials_removed += 1;
            delete(&path, &mut report)?;
        }
    }

    // Nobody holds or is opening a key lock while we hold the guard exclusively, so the key
    // lock files can go (they are recreated on demand).
    if !dry_run {
        for path in read_dir_sorted(&locks_dir)? {
            if path.file_name().is_some_and(|n| n != lock::GC_LOCK) && path.is_file() {
                atomic::remove_file(&path)?;
            }
        }
    }
    Ok(report)
}
