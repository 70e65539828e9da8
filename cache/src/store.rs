//! The store: what running and keying stages ask of a cache, whatever holds the bytes.
//!
//! The engine works against [`Store`] only (execution, freshness, the `outputs:` copy), so the
//! folder on disk ([`Cache`]) is one implementation and a remote object store can be another,
//! with the same calls: objects by digest (verified on read), entries by key, a per-key lease
//! that keeps two runs from computing one key at once, the partial states of unfinished runs,
//! and named refs. No caller sees where a store keeps anything; paths appear only in the
//! messages of [`CacheError`].

use std::fmt;
use std::fs::File;

use crate::{Cache, CacheError, Digest, Entry, ObjectWriter};

/// The right to compute one key, held until dropped (see [`Store::lease`]).
pub struct Lease(#[allow(dead_code)] Box<dyn Send + Sync>);

impl Lease {
    /// Wraps whatever keeps the lease alive (a lock file, a renewal thread); dropping the
    /// lease drops it.
    pub fn new(holder: impl Send + Sync + 'static) -> Lease {
        Lease(Box::new(holder))
    }
}

impl fmt::Debug for Lease {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Lease")
    }
}

/// Objects, entries, leases, partial states and refs: everything execution and freshness use.
///
/// Objects are immutable byte strings named by their blake3 digest; a read that finds bytes
/// not matching the digest returns [`CacheError::Corrupt`] (and the store forgets the object),
/// a read of an absent one [`CacheError::MissingObject`]. An entry is stored only after every
/// object it names.
pub trait Store: Send + Sync {
    /// Stores `bytes` and returns their digest; storing bytes already present does nothing.
    fn put_object(&self, bytes: &[u8]) -> Result<Digest, CacheError>;
    /// The bytes of an object, checked against its digest.
    fn get_object(&self, digest: &Digest) -> Result<Vec<u8>, CacheError>;
    /// An object too large to hold in memory, as an open file positioned at its start, after
    /// its content was checked against its digest.
    fn open_object(&self, digest: &Digest) -> Result<File, CacheError>;
    /// Starts writing an object piece by piece; [`ObjectWriter::commit`] stores it.
    fn object_writer(&self) -> Result<ObjectWriter, CacheError>;
    /// Whether an object is stored (its content is checked only when read).
    fn has_object(&self, digest: &Digest) -> Result<bool, CacheError>;
    /// The entry under `key`; a damaged one counts as absent.
    fn get_entry(&self, key: &Digest) -> Result<Option<Entry>, CacheError>;
    /// Stores `entry` under `key`; every object it names must be stored already.
    fn put_entry(&self, key: &Digest, entry: &Entry) -> Result<(), CacheError>;
    /// Whether every output object of `entry` is stored.
    fn has_outputs(&self, entry: &Entry) -> Result<bool, CacheError> {
        for digest in entry.outputs.values() {
            if !self.has_object(digest)? {
                return Ok(false);
            }
        }
        Ok(true)
    }
    /// Waits until this caller alone may compute `key` (against other threads, processes and,
    /// for a shared store, machines); the lease ends when dropped or when its holder dies.
    fn lease(&self, key: &Digest) -> Result<Lease, CacheError>;
    /// What an unfinished run of `key` saved to resume from; a damaged state reads as absent.
    /// Call it while holding the key's lease.
    fn get_partial(&self, key: &Digest) -> Result<Option<Vec<u8>>, CacheError>;
    /// Replaces the partial state of `key`, atomically. Call it while holding the key's lease.
    fn put_partial(&self, key: &Digest, state: &[u8]) -> Result<(), CacheError>;
    /// Removes the partial state of `key`, if there is one.
    fn remove_partial(&self, key: &Digest) -> Result<(), CacheError>;
    /// Whether an unfinished run of `key` left a partial state (not checked).
    fn has_partial(&self, key: &Digest) -> Result<bool, CacheError>;
    /// The key a named ref points at; a damaged ref counts as absent.
    fn get_ref(&self, name: &str) -> Result<Option<Digest>, CacheError>;
    /// Points the named ref at `key`.
    fn put_ref(&self, name: &str, key: &Digest) -> Result<(), CacheError>;
}

/// The folder on disk is a store; its lease is the key's lock file.
impl Store for Cache {
    fn put_object(&self, bytes: &[u8]) -> Result<Digest, CacheError> {
        Cache::put_object(self, bytes)
    }
    fn get_object(&self, digest: &Digest) -> Result<Vec<u8>, CacheError> {
        Cache::get_object(self, digest)
    }
    fn open_object(&self, digest: &Digest) -> Result<File, CacheError> {
        Cache::open_object(self, digest)
    }
    fn object_writer(&self) -> Result<ObjectWriter, CacheError> {
        Cache::object_writer(self)
    }
    fn has_object(&self, digest: &Digest) -> Result<bool, CacheError> {
        Ok(Cache::has_object(self, digest))
    }
    fn get_entry(&self, key: &Digest) -> Result<Option<Entry>, CacheError> {
        Cache::get_entry(self, key)
    }
    fn put_entry(&self, key: &Digest, entry: &Entry) -> Result<(), CacheError> {
        Cache::put_entry(self, key, entry)
    }
    fn has_outputs(&self, entry: &Entry) -> Result<bool, CacheError> {
        Ok(Cache::has_outputs(self, entry))
    }
    fn lease(&self, key: &Digest) -> Result<Lease, CacheError> {
        Ok(Lease::new(self.lock_key(key)?))
    }
    fn get_partial(&self, key: &Digest) -> Result<Option<Vec<u8>>, CacheError> {
        Cache::get_partial(self, key)
    }
    fn put_partial(&self, key: &Digest, state: &[u8]) -> Result<(), CacheError> {
        Cache::put_partial(self, key, state)
    }
    fn remove_partial(&self, key: &Digest) -> Result<(), CacheError> {
        Cache::remove_partial(self, key)
    }
    fn has_partial(&self, key: &Digest) -> Result<bool, CacheError> {
        Ok(Cache::has_partial(self, key))
    }
    fn get_ref(&self, name: &str) -> Result<Option<Digest>, CacheError> {
        Cache::get_ref(self, name)
    }
    fn put_ref(&self, name: &str, key: &Digest) -> Result<(), CacheError> {
        Cache::put_ref(self, name, key)
    }
}
