//! Objects too large to hold in memory: written through [`ObjectWriter`] (a temporary file in
//! `tmp/`, hashed while it is written, then committed by the write protocol's rename) and read
//! through [`Cache::open_object`] (the file, after its content was checked against its name).

use std::fs::{self, File};
use std::io::{self, Read, Seek, Write};

use crate::digest::RAYON_THRESHOLD;
use crate::{atomic, remove_if_same_file, Cache, CacheError, Digest};

/// Buffer of [`ObjectWriter`] and of [`Cache::open_object`]'s check: large enough that blake3
/// hashes whole megabytes at a time, with all its SIMD lanes busy.
const CHUNK: usize = 1 << 20;

/// An object being written piece by piece. The bytes go to a fresh temporary file in the
/// cache's `tmp/` and through a blake3 hasher at the same time; [`commit`](Self::commit) then
/// stores the file under its digest exactly as [`Cache::put_object`] stores bytes (flushed,
/// renamed, folder flushed), so a reader never sees a partial object. Dropping the writer
/// without committing removes the temporary file (a killed process leaves it for the next
/// exclusive `Cache::open`). Like every object write, call it while holding the key's lock.
pub struct ObjectWriter {
    cache: Cache,
    file: tempfile::NamedTempFile,
    hasher: blake3::Hasher,
    buffer: Vec<u8>,
    len: u64,
}

impl std::fmt::Debug for ObjectWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ObjectWriter")
            .field("path", &self.file.path())
            .field("len", &self.len)
            .finish()
    }
}

impl Cache {
    /// Starts writing an object whose bytes are not all in memory at once.
    pub fn object_writer(&self) -> Result<ObjectWriter, CacheError> {
        let tmp = self.tmp_dir();
        let file = tempfile::Builder::new()
            .prefix("w-")
            .tempfile_in(&tmp)
            .map_err(CacheError::io(&tmp))?;
        Ok(ObjectWriter {
            cache: self.clone(),
            file,
            hasher: blake3::Hasher::new(),
            buffer: Vec::with_capacity(CHUNK),
            len: 0,
        })
    }

    /// The stored object `d` as an open file, positioned at its start, after checking that its
    /// content hashes to `d` (read once, a megabyte at a time, so that the object need not fit
    /// in memory). A corrupt object is removed and reported as [`CacheError::Corrupt`], an
    /// absent one as [`CacheError::MissingObject`], exactly as [`Cache::get_object`] does.
    pub fn open_object(&self, d: &Digest) -> Result<File, CacheError> {
        let path = self.object_path(d);
        let mut file = match File::open(&path) {
            Ok(file) => file,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                return Err(CacheError::MissingObject { digest: *d, path });
            }
            Err(source) => return Err(CacheError::Io { path, source }),
        };
        let mut hasher = blake3::Hasher::new();
        let mut buffer = vec![0u8; CHUNK];
        loop {
            let n = read_full(&mut file, &mut buffer).map_err(CacheError::io(&path))?;
            hash(&mut hasher, &buffer[..n]);
            if n < buffer.len() {
                break;
            }
        }
        if Digest(*hasher.finalize().as_bytes()) != *d {
            remove_if_same_file(&file, &path)?;
            return Err(CacheError::Corrupt { digest: *d, path });
        }
        file.rewind().map_err(CacheError::io(&path))?;
        Ok(file)
    }
}

impl ObjectWriter {
    /// The number of bytes written so far.
    pub fn len(&self) -> u64 {
        self.len + self.buffer.len() as u64
    }

    /// Whether nothing was written yet.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Stores what was written under its digest and returns the digest. An object already
    /// stored with the same length is kept as it is (like [`Cache::put_object`]).
    pub fn commit(mut self) -> Result<Digest, CacheError> {
        self.drain()?;
        let digest = Digest(*self.hasher.finalize().as_bytes());
        let dest = self.cache.object_path(&digest);
        if fs::metadata(&dest).is_ok_and(|m| m.is_file() && m.len() == self.len) {
            return Ok(digest);
        }
        atomic::persist(self.file, &dest)?;
        Ok(digest)
    }

    fn drain(&mut self) -> Result<(), CacheError> {
        if self.buffer.is_empty() {
            return Ok(());
        }
        let path = self.file.path().to_owned();
        self.file.write_all(&self.buffer).map_err(CacheError::io(&path))?;
        hash(&mut self.hasher, &self.buffer);
        self.len += self.buffer.len() as u64;
        self.buffer.clear();
        Ok(())
    }
}

impl Write for ObjectWriter {
    fn write(&mut self, bytes: &[u8]) -> io::Result<usize> {
        if self.buffer.len() + bytes.len() > CHUNK {
            self.drain().map_err(io::Error::other)?;
        }
        if bytes.len() >= CHUNK {
            self.file.write_all(bytes)?;
            hash(&mut self.hasher, bytes);
            self.len += bytes.len() as u64;
        } else {
            self.buffer.extend_from_slice(bytes);
        }
        Ok(bytes.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        self.drain().map_err(io::Error::other)
    }
}

fn hash(hasher: &mut blake3::Hasher, bytes: &[u8]) {
    if bytes.len() >= RAYON_THRESHOLD {
        hasher.update_rayon(bytes);
    } else {
        hasher.update(bytes);
    }
}

/// Reads until `buffer` is full or the file ends; the number of bytes read.
fn read_full(file: &mut File, buffer: &mut [u8]) -> io::Result<usize> {
    let mut filled = 0;
    while filled < buffer.len() {
        match file.read(&mut buffer[filled..]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(filled)
}
