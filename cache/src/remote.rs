//! The remote cache: an S3-compatible bucket (through the `object_store` crate) shared by
//! machines, and [`Layered`], the local folder with the bucket behind it, as one [`Store`].
//!
//! # Layout under `s3://bucket/prefix`
//!
//! ```text
//! <prefix>/objects/<hex>   an object, named by the blake3 digest of its bytes
//! <prefix>/entries/<hex>   the entry under a key (the JSON of `Entry`, as on disk)
//! <prefix>/leases/<hex>    who computes a key now: {"owner", "expires_unix_ms"}
//! ```
//!
//! # Protocol
//!
//! - Objects and entries are written with create-only puts (`If-None-Match: *`,
//!   `PutMode::Create`): `AlreadyExists` means another machine stored the same name, which for
//!   an object is the same bytes and for an entry the same computation, so it is success. An
//!   object larger than [`MULTIPART_ABOVE`] goes up as a multipart upload, which S3 makes
//!   visible only when it is completed; a smaller one in one put. So a partial upload is never
//!   visible, whenever the client or the server dies. Objects go up before their entry.
//! - Every download is hashed while it is written into the local cache and stored only if it
//!   matches its name. A mismatch is fetched once more; a second mismatch deletes the remote
//!   object (so that a recomputation can store the right bytes with a create-only put) and the
//!   entry that names it counts as absent: its key is recomputed, the bytes are never used.
//! - A lease is an object created with a create-only put, holding its owner and an expiry; its
//!   holder renews it (a conditional put on its ETag, `If-Match`) a third of the way to the
//!   expiry and deletes it when done. A controller that finds an expired lease takes it over
//!   with the same conditional put, so of two that try, one wins. Two controllers on two
//!   machines therefore never compute one key at once, and a killed one holds its keys only
//!   until its leases expire.
//!
//! # Round trips
//!
//! [`Layered`] asks the bucket only for what the local folder lacks: a run whose entries and
//! objects are all local makes no request at all (the client is built without connecting).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use futures_util::StreamExt;
use object_store::aws::{AmazonS3, AmazonS3Builder};
use object_store::path::Path;
use object_store::{
    BackoffConfig, ObjectStore, ObjectStoreExt, PutMode, PutOptions, PutPayload, RetryConfig,
    UpdateVersion, WriteMultipart,
};
use serde::{Deserialize, Serialize};

use crate::{Cache, CacheError, Digest, Entry, KeyLock, Lease, ObjectWriter, Store};

/// Objects larger than this go up as multipart uploads (parts of [`PART`] bytes).
pub const MULTIPART_ABOVE: u64 = 32 << 20;
const PART: usize = 16 << 20;
/// How long a lease lives without renewal.
const LEASE_TTL: Duration = Duration::from_secs(30);

/// An S3-compatible bucket (and prefix) holding a cache: objects, entries, leases.
pub struct Remote {
    url: String,
    store: Arc<AmazonS3>,
    prefix: Path,
    runtime: tokio::runtime::Runtime,
    requests: AtomicU64,
    owner: String,
    lease_ttl: Duration,
}

impl std::fmt::Debug for Remote {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Remote").field("url", &self.url).finish()
    }
}

/// One object or entry of a bucket listing, named by its digest or key.
#[derive(Debug, Clone, Copy)]
pub struct Listed {
    pub digest: Digest,
    pub size: u64,
    /// When it was last written, in Unix seconds.
    pub modified_unix: i64,
}

/// What a lease object says.
#[derive(Debug, Serialize, Deserialize)]
struct LeaseBody {
    owner: String,
    expires_unix_ms: u64,
}

fn remote_error(url: &str, what: impl Into<String>, source: object_store::Error) -> CacheError {
    CacheError::Remote { url: url.to_string(), what: what.into(), source: Box::new(source) }
}

fn now_ms() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_millis() as u64).unwrap_or(0)
}

impl Remote {
    /// The bucket and prefix of `url` (`s3://bucket/prefix`), with the endpoint, region and
    /// credentials of the standard AWS environment variables (`AWS_ENDPOINT`, `AWS_REGION`,
    /// `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, `AWS_ALLOW_HTTP` for a plain-HTTP server).
    /// Nothing is sent until a call needs the bucket.
    pub fn open(url: &str) -> Result<Remote, CacheError> {
        let bad =
            |reason: &str| CacheError::BadRemote { url: url.to_string(), reason: reason.into() };
        let rest = url.strip_prefix("s3://").ok_or_else(|| bad("it must start with `s3://`"))?;
        let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
        if bucket.is_empty() {
            return Err(bad("it names no bucket"));
        }
        let retry = RetryConfig {
            backoff: BackoffConfig {
                init_backoff: Duration::from_millis(100),
                max_backoff: Duration::from_secs(2),
                base: 2.0,
            },
            max_retries: 8,
            retry_timeout: Duration::from_secs(20),
        };
        let mut builder = AmazonS3Builder::from_env().with_bucket_name(bucket).with_retry(retry);
        if std::env::var_os("AWS_REGION").is_none()
            && std::env::var_os("AWS_DEFAULT_REGION").is_none()
        {
            builder = builder.with_region("us-east-1");
        }
        let store = builder
            .build()
            .map_err(|e| CacheError::BadRemote { url: url.to_string(), reason: e.to_string() })?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("pipeline-remote")
            .enable_all()
            .build()
            .map_err(|e| CacheError::Io { path: PathBuf::from(url), source: e })?;
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_else(|_| "host".into());
        Ok(Remote {
            url: url.trim_end_matches('/').to_string(),
            store: Arc::new(store),
            prefix: Path::from(prefix.trim_matches('/')),
            runtime,
            requests: AtomicU64::new(0),
            owner: format!("{host}:{}:{}", std::process::id(), now_ms()),
            lease_ttl: std::env::var("PIPELINE_LEASE_TTL_MS")
                .ok()
                .and_then(|v| v.parse().ok())
                .map(Duration::from_millis)
                .unwrap_or(LEASE_TTL),
        })
    }

    /// The URL it was opened with.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// How many requests this client has sent.
    pub fn requests(&self) -> u64 {
        self.requests.load(Ordering::Relaxed)
    }

    fn count(&self) {
        self.requests.fetch_add(1, Ordering::Relaxed);
    }

    fn path(&self, folder: &str, d: &Digest) -> Path {
        let mut parts: Vec<String> = self.prefix.parts().map(|p| p.as_ref().to_string()).collect();
        parts.push(folder.to_string());
        parts.push(d.to_hex());
        Path::from_iter(parts)
    }

    fn shown(&self, folder: &str, d: &Digest) -> PathBuf {
        PathBuf::from(format!("{}/{folder}/{}", self.url, d.to_hex()))
    }

    fn folder(&self, folder: &str) -> Path {
        let mut parts: Vec<String> = self.prefix.parts().map(|p| p.as_ref().to_string()).collect();
        parts.push(folder.to_string());
        Path::from_iter(parts)
    }

    fn block<T>(&self, f: impl std::future::Future<Output = T>) -> T {
        self.runtime.block_on(f)
    }

    /// Whether the bucket holds object `d` (one HEAD).
    pub fn has_object(&self, d: &Digest) -> Result<bool, CacheError> {
        self.count();
        match self.block(self.store.head(&self.path("objects", d))) {
            Ok(_) => Ok(true),
            Err(object_store::Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(remote_error(&self.url, format!("cannot look for object {d}"), e)),
        }
    }

    /// Downloads object `d` into `local`, hashing it on the way; it is stored there only if
    /// its bytes match `d`. A mismatch is fetched once more, then the remote object is deleted
    /// and reported as [`CacheError::Corrupt`]; an absent one as [`CacheError::MissingObject`].
    pub fn fetch_object(&self, d: &Digest, local: &Cache) -> Result<(), CacheError> {
        for _attempt in 0..2 {
            let writer = local.object_writer()?;
            match self.download(d, writer)? {
                Some(true) => return Ok(()),
                Some(false) => continue,
                None => {
                    return Err(CacheError::MissingObject {
                        digest: *d,
                        path: self.shown("objects", d),
                    })
                }
            }
        }
        self.delete_object(d)?;
        Err(CacheError::Corrupt { digest: *d, path: self.shown("objects", d) })
    }

    /// `Some(matches)`, or `None` when the object is absent.
    fn download(&self, d: &Digest, mut writer: ObjectWriter) -> Result<Option<bool>, CacheError> {
        let location = self.path("objects", d);
        let what = || format!("cannot download object {d}");
        self.count();
        let result = self.block(async {
            let got = match self.store.get(&location).await {
                Ok(g) => g,
                Err(object_store::Error::NotFound { .. }) => return Ok(None),
                Err(e) => return Err(remote_error(&self.url, what(), e)),
            };
            let mut stream = got.into_stream();
            while let Some(chunk) = stream.next().await {
                let chunk = chunk.map_err(|e| remote_error(&self.url, what(), e))?;
                writer
                    .write_all(&chunk)
                    .map_err(|e| CacheError::Io { path: self.shown("objects", d), source: e })?;
            }
            Ok(Some(writer))
        })?;
        match result {
            None => Ok(None),
            Some(writer) => writer.commit_as(d).map(Some),
        }
    }

    /// Uploads local object `d` unless the bucket has it: in one create-only put, or as a
    /// multipart upload (completed last) when it is larger than [`MULTIPART_ABOVE`].
    pub fn upload_object(&self, d: &Digest, local: &Cache) -> Result<(), CacheError> {
        let location = self.path("objects", d);
        let what = || format!("cannot upload object {d}");
        let mut file = local.open_object(d)?;
        let len = file.metadata().map(|m| m.len()).unwrap_or(0);
        if len <= MULTIPART_ABOVE {
            let mut bytes = Vec::with_capacity(len as usize);
            file.read_to_end(&mut bytes)
                .map_err(|e| CacheError::Io { path: PathBuf::from(d.to_hex()), source: e })?;
            return self.create(&location, bytes.into(), what);
        }
        if self.has_object(d)? {
            return Ok(());
        }
        self.count();
        self.block(async {
            let upload = self
                .store
                .put_multipart(&location)
                .await
                .map_err(|e| remote_error(&self.url, what(), e))?;
            let mut write = WriteMultipart::new_with_chunk_size(upload, PART);
            let mut buffer = vec![0u8; PART];
            loop {
                let n = read_full(&mut file, &mut buffer)
                    .map_err(|e| CacheError::Io { path: PathBuf::from(d.to_hex()), source: e })?;
                if n == 0 {
                    break;
                }
                if let Err(e) = write.wait_for_capacity(4).await {
                    let _ = write.abort().await;
                    return Err(remote_error(&self.url, what(), e));
                }
                self.count();
                write.write(&buffer[..n]);
                if n < buffer.len() {
                    break;
                }
            }
            match write.finish().await {
                Ok(_) => Ok(()),
                Err(e) => Err(remote_error(&self.url, what(), e)),
            }
        })
    }

    /// A create-only put; `AlreadyExists` (someone stored the same name) is success.
    fn create(
        &self,
        location: &Path,
        payload: PutPayload,
        what: impl Fn() -> String,
    ) -> Result<(), CacheError> {
        self.count();
        let options = PutOptions { mode: PutMode::Create, ..PutOptions::default() };
        match self.block(self.store.put_opts(location, payload, options)) {
            Ok(_) | Err(object_store::Error::AlreadyExists { .. }) => Ok(()),
            Err(e) => Err(remote_error(&self.url, what(), e)),
        }
    }

    /// Deletes object `d` (absent is fine).
    pub fn delete_object(&self, d: &Digest) -> Result<(), CacheError> {
        self.delete(&self.path("objects", d), || format!("cannot delete object {d}"))
    }

    /// Deletes the entry under `key` (absent is fine).
    pub fn delete_entry(&self, key: &Digest) -> Result<(), CacheError> {
        self.delete(&self.path("entries", key), || format!("cannot delete entry {key}"))
    }

    fn delete(&self, location: &Path, what: impl Fn() -> String) -> Result<(), CacheError> {
        self.count();
        match self.block(self.store.delete(location)) {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(remote_error(&self.url, what(), e)),
        }
    }

    /// The entry under `key`; a damaged one counts as absent.
    pub fn get_entry(&self, key: &Digest) -> Result<Option<Entry>, CacheError> {
        self.count();
        let location = self.path("entries", key);
        let bytes = self.block(async {
            match self.store.get(&location).await {
                Ok(g) => g.bytes().await.map(Some),
                Err(object_store::Error::NotFound { .. }) => Ok(None),
                Err(e) => Err(e),
            }
        });
        match bytes {
            Ok(Some(b)) => Ok(serde_json::from_slice(&b).ok()),
            Ok(None) => Ok(None),
            Err(e) => Err(remote_error(&self.url, format!("cannot read entry {key}"), e)),
        }
    }

    /// Stores `entry` under `key` (create-only); its objects must be in the bucket already.
    pub fn put_entry(&self, key: &Digest, entry: &Entry) -> Result<(), CacheError> {
        let bytes = serde_json::to_vec_pretty(entry)
            .map_err(|e| CacheError::InvalidEntry { key: *key, reason: e.to_string() })?;
        self.create(&self.path("entries", key), bytes.into(), || {
            format!("cannot store entry {key}")
        })
    }

    /// Uploads the objects of `entry` (those the bucket lacks), then the entry.
    pub fn push_entry(&self, key: &Digest, entry: &Entry, local: &Cache) -> Result<(), CacheError> {
        for d in entry.outputs.values() {
            self.upload_object(d, local)?;
        }
        self.put_entry(key, entry)
    }

    /// The keys of every entry in the bucket.
    pub fn entry_keys(&self) -> Result<Vec<Digest>, CacheError> {
        Ok(self.list("entries")?.into_iter().map(|l| l.digest).collect())
    }

    /// Every object in the bucket with its size and last-modified time.
    pub fn objects(&self) -> Result<Vec<Listed>, CacheError> {
        self.list("objects")
    }

    fn list(&self, folder: &str) -> Result<Vec<Listed>, CacheError> {
        self.count();
        let prefix = self.folder(folder);
        let metas = self.block(async {
            let mut out = Vec::new();
            let mut stream = self.store.list(Some(&prefix));
            while let Some(meta) = stream.next().await {
                out.push(meta?);
            }
            Ok::<_, object_store::Error>(out)
        });
        let metas =
            metas.map_err(|e| remote_error(&self.url, format!("cannot list {folder}/"), e))?;
        Ok(metas
            .into_iter()
            .filter_map(|m| {
                let digest = m.location.filename()?.parse::<Digest>().ok()?;
                Some(Listed { digest, size: m.size, modified_unix: m.last_modified.timestamp() })
            })
            .collect())
    }

    /// Waits until this process alone may compute `key` among every machine using the bucket;
    /// the lease is renewed until dropped, then deleted.
    pub fn lease(self: &Arc<Self>, key: &Digest) -> Result<RemoteLease, CacheError> {
        let location = self.path("leases", key);
        let what = || format!("cannot take the lease of key {key}");
        let mut wait = Duration::from_millis(50);
        loop {
            let body = self.lease_body();
            self.count();
            let create = PutOptions { mode: PutMode::Create, ..PutOptions::default() };
            match self.block(self.store.put_opts(&location, body.clone(), create)) {
                Ok(put) => return Ok(self.held(location, put.e_tag, put.version)),
                Err(object_store::Error::AlreadyExists { .. }) => {}
                // Some servers answer a racing create with 412 rather than 409.
                Err(object_store::Error::Precondition { .. }) => {}
                Err(e) => return Err(remote_error(&self.url, what(), e)),
            }
            // Someone holds it, or held it and died: take it over once it has expired.
            self.count();
            let current = self.block(async {
                match self.store.get(&location).await {
                    Ok(g) => {
                        let meta = g.meta.clone();
                        g.bytes().await.map(|b| Some((meta, b)))
                    }
                    Err(object_store::Error::NotFound { .. }) => Ok(None),
                    Err(e) => Err(e),
                }
            });
            match current.map_err(|e| remote_error(&self.url, what(), e))? {
                None => continue,
                Some((meta, bytes)) => {
                    let expired = serde_json::from_slice::<LeaseBody>(&bytes)
                        .ok()
                        .is_none_or(|b| b.expires_unix_ms < now_ms());
                    if expired {
                        let version = UpdateVersion { e_tag: meta.e_tag, version: meta.version };
                        let update =
                            PutOptions { mode: PutMode::Update(version), ..PutOptions::default() };
                        self.count();
                        match self.block(self.store.put_opts(&location, body, update)) {
                            Ok(put) => return Ok(self.held(location, put.e_tag, put.version)),
                            Err(object_store::Error::Precondition { .. })
                            | Err(object_store::Error::NotFound { .. }) => continue,
                            Err(e) => return Err(remote_error(&self.url, what(), e)),
                        }
                    }
                }
            }
            std::thread::sleep(wait);
            wait = (wait * 2).min(Duration::from_secs(1));
        }
    }

    fn lease_body(&self) -> PutPayload {
        let body = LeaseBody {
            owner: self.owner.clone(),
            expires_unix_ms: now_ms() + self.lease_ttl.as_millis() as u64,
        };
        serde_json::to_vec(&body).unwrap_or_default().into()
    }

    fn held(
        self: &Arc<Self>,
        location: Path,
        e_tag: Option<String>,
        version: Option<String>,
    ) -> RemoteLease {
        let (stop, stopped) = mpsc::channel::<()>();
        let remote = Arc::clone(self);
        let version = Arc::new(Mutex::new(UpdateVersion { e_tag, version }));
        let current = Arc::clone(&version);
        let at = location.clone();
        let renewer = std::thread::spawn(move || loop {
            match stopped.recv_timeout(remote.lease_ttl / 3) {
                Err(RecvTimeoutError::Timeout) => {}
                _ => return,
            }
            let Ok(mut v) = current.lock() else { return };
            let update = PutOptions { mode: PutMode::Update(v.clone()), ..PutOptions::default() };
            remote.count();
            match remote.block(remote.store.put_opts(&at, remote.lease_body(), update)) {
                Ok(put) => *v = UpdateVersion { e_tag: put.e_tag, version: put.version },
                // Taken over (we were too slow to renew) or removed: nothing more to renew.
                Err(_) => return,
            }
        });
        RemoteLease {
            remote: Arc::clone(self),
            location,
            version,
            stop: Some(stop),
            renewer: Some(renewer),
        }
    }
}

/// A held remote lease: renewed by a thread until dropped, then deleted.
pub struct RemoteLease {
    remote: Arc<Remote>,
    location: Path,
    version: Arc<Mutex<UpdateVersion>>,
    stop: Option<mpsc::Sender<()>>,
    renewer: Option<std::thread::JoinHandle<()>>,
}

impl Drop for RemoteLease {
    fn drop(&mut self) {
        drop(self.stop.take());
        if let Some(t) = self.renewer.take() {
            let _ = t.join();
        }
        // Delete it only while it is still ours (not taken over after an expiry).
        let ours = self.version.lock().ok().and_then(|v| v.e_tag.clone());
        self.remote.count();
        let head = self.remote.block(self.remote.store.head(&self.location));
        if head.is_ok_and(|m| m.e_tag.is_some() && m.e_tag == ours) {
            self.remote.count();
            let _ = self.remote.block(self.remote.store.delete(&self.location));
        }
    }
}

fn read_full(file: &mut File, buffer: &mut [u8]) -> std::io::Result<usize> {
    let mut filled = 0;
    while filled < buffer.len() {
        match file.read(&mut buffer[filled..]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(filled)
}

/// The local folder with a remote bucket behind it: reads go to the bucket only for what the
/// folder lacks (and what they fetch is verified and kept in the folder), a computed entry goes
/// up with its objects before it is written locally, and a key's lease is the local lock and
/// the remote lease together.
#[derive(Debug, Clone)]
pub struct Layered {
    local: Cache,
    remote: Arc<Remote>,
}

impl Layered {
    pub fn new(local: Cache, remote: Remote) -> Layered {
        Layered { local, remote: Arc::new(remote) }
    }

    pub fn local(&self) -> &Cache {
        &self.local
    }

    pub fn remote(&self) -> &Remote {
        &self.remote
    }

    /// Fetches object `d` into the folder unless it is there.
    fn ensure_local(&self, d: &Digest) -> Result<(), CacheError> {
        if self.local.has_object(d) {
            return Ok(());
        }
        self.remote.fetch_object(d, &self.local)
    }

    /// Fetches what `entry` names into the folder; `false` when an object is missing or corrupt
    /// in the bucket (the entry is then of no use).
    fn fetch_outputs(&self, entry: &Entry) -> Result<bool, CacheError> {
        for d in entry.outputs.values() {
            match self.ensure_local(d) {
                Ok(()) => {}
                Err(CacheError::MissingObject { .. }) | Err(CacheError::Corrupt { .. }) => {
                    return Ok(false)
                }
                Err(e) => return Err(e),
            }
        }
        Ok(true)
    }

    /// The entry under `key` from the bucket, fetched into the folder with its objects;
    /// `None` when the bucket has none or cannot deliver all its objects intact.
    pub fn pull_entry(&self, key: &Digest) -> Result<Option<Entry>, CacheError> {
        let Some(entry) = self.remote.get_entry(key)? else { return Ok(None) };
        if !self.fetch_outputs(&entry)? {
            return Ok(None);
        }
        self.local.put_entry(key, &entry)?;
        Ok(Some(entry))
    }
}

impl Store for Layered {
    fn put_object(&self, bytes: &[u8]) -> Result<Digest, CacheError> {
        self.local.put_object(bytes)
    }
    fn get_object(&self, digest: &Digest) -> Result<Vec<u8>, CacheError> {
        // Absent here, or found corrupt here (and removed): fetched from the bucket.
        match self.local.get_object(digest) {
            Err(CacheError::MissingObject { .. }) | Err(CacheError::Corrupt { .. }) => {
                self.remote.fetch_object(digest, &self.local)?;
                self.local.get_object(digest)
            }
            other => other,
        }
    }
    fn open_object(&self, digest: &Digest) -> Result<File, CacheError> {
        // Absent here, or found corrupt here (and removed): fetched from the bucket.
        match self.local.open_object(digest) {
            Err(CacheError::MissingObject { .. }) | Err(CacheError::Corrupt { .. }) => {
                self.remote.fetch_object(digest, &self.local)?;
                self.local.open_object(digest)
            }
            other => other,
        }
    }
    fn object_writer(&self) -> Result<ObjectWriter, CacheError> {
        self.local.object_writer()
    }
    fn has_object(&self, digest: &Digest) -> Result<bool, CacheError> {
        Ok(self.local.has_object(digest) || self.remote.has_object(digest)?)
    }
    fn get_entry(&self, key: &Digest) -> Result<Option<Entry>, CacheError> {
        match self.local.get_entry(key)? {
            Some(e) if self.local.has_outputs(&e) => Ok(Some(e)),
            local => Ok(self.pull_entry(key)?.or(local)),
        }
    }
    fn put_entry(&self, key: &Digest, entry: &Entry) -> Result<(), CacheError> {
        // Up first: a run reports success only once the bucket has its results.
        self.remote.push_entry(key, entry, &self.local)?;
        self.local.put_entry(key, entry)
    }
    fn has_outputs(&self, entry: &Entry) -> Result<bool, CacheError> {
        if self.local.has_outputs(entry) {
            return Ok(true);
        }
        self.fetch_outputs(entry)
    }
    fn lease(&self, key: &Digest) -> Result<Lease, CacheError> {
        let local: KeyLock = self.local.lock_key(key)?;
        let remote = self.remote.lease(key)?;
        Ok(Lease::new((local, remote)))
    }
    fn get_partial(&self, key: &Digest) -> Result<Option<Vec<u8>>, CacheError> {
        self.local.get_partial(key)
    }
    fn put_partial(&self, key: &Digest, state: &[u8]) -> Result<(), CacheError> {
        self.local.put_partial(key, state)
    }
    fn remove_partial(&self, key: &Digest) -> Result<(), CacheError> {
        self.local.remove_partial(key)
    }
    fn has_partial(&self, key: &Digest) -> Result<bool, CacheError> {
        Ok(self.local.has_partial(key))
    }
    fn get_ref(&self, name: &str) -> Result<Option<Digest>, CacheError> {
        self.local.get_ref(name)
    }
    fn put_ref(&self, name: &str, key: &Digest) -> Result<(), CacheError> {
        self.local.put_ref(name, key)
    }
}

/// What `gc --remote` removed and kept.
#[derive(Debug, Default, Clone, Serialize)]
pub struct RemoteGcReport {
    pub entries_removed: usize,
    pub objects_removed: usize,
    pub bytes_freed: u64,
    pub entries_kept: usize,
    pub objects_kept: usize,
}

impl Remote {
    /// Removes every entry whose key is not in `keep`, then every object no remaining entry
    /// names, except objects younger than `grace` (an upload whose entry is not written yet).
    pub fn gc(
        &self,
        keep: &std::collections::BTreeSet<Digest>,
        grace: Duration,
        dry_run: bool,
    ) -> Result<RemoteGcReport, CacheError> {
        let mut report = RemoteGcReport::default();
        let mut named = std::collections::BTreeSet::new();
        for key in self.entry_keys()? {
            if keep.contains(&key) {
                report.entries_kept += 1;
                if let Some(e) = self.get_entry(&key)? {
                    named.extend(e.outputs.values().copied());
                }
                continue;
            }
            report.entries_removed += 1;
            if !dry_run {
                self.delete_entry(&key)?;
            }
        }
        let now =
            SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs() as i64).unwrap_or(0);
        let objects: BTreeMap<Digest, (u64, i64)> =
            self.objects()?.into_iter().map(|l| (l.digest, (l.size, l.modified_unix))).collect();
        for (d, (size, modified)) in objects {
            if named.contains(&d) || now - modified < grace.as_secs() as i64 {
                report.objects_kept += 1;
                continue;
            }
            report.objects_removed += 1;
            report.bytes_freed += size;
            if !dry_run {
                self.delete_object(&d)?;
            }
        }
        Ok(report)
    }
}
