//! Single-process behavior of the cache: objects, entries, refs, corruption, layout, verify, gc.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

use cache::{digest_bytes, Cache, CacheError, Digest, Entry};

fn entry(outputs: &[(&str, Digest)]) -> Entry {
    Entry {
        key_document: serde_json::json!({ "kind": "test", "with": { "n": 3 } }),
        outputs: outputs.iter().map(|(p, d)| (p.to_string(), *d)).collect(),
        seconds: 0.25,
        finished_unix: 1_700_000_000,
        versions: BTreeMap::from([("pipeline".to_string(), "0.1.0".to_string())]),
    }
}

fn tmp_files(root: &Path) -> Vec<String> {
    fs::read_dir(root.join("tmp"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n != ".active")
        .collect()
}

// Where the documented layout puts things (`objects/ab/cdef…`, `entries/ab/cdef….json`,
// `partial/<key>.state`): the tests check the layout itself, so they spell it out.
fn object_path(cache: &Cache, d: &Digest) -> PathBuf {
    let hex = d.to_hex();
    cache.root().join("objects").join(&hex[..2]).join(&hex[2..])
}

fn entry_path(cache: &Cache, key: &Digest) -> PathBuf {
    let hex = key.to_hex();
    cache.root().join("entries").join(&hex[..2]).join(format!("{}.json", &hex[2..]))
}

fn partial_path(cache: &Cache, key: &Digest) -> PathBuf {
    cache.root().join("partial").join(format!("{key}.state"))
}

fn flip_byte(path: &Path, at: usize) {
    let mut bytes = fs::read(path).unwrap();
    bytes[at] ^= 0x40;
    fs::write(path, bytes).unwrap();
}

#[test]
fn objects_round_trip_and_are_sharded() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(&dir.path().join(".pipeline")).unwrap();
    let big: Vec<u8> = (0..1_000_003u32).map(|i| (i % 253) as u8).collect();
    for bytes in [&b""[..], b"hello", &big] {
        let d = cache.put_object(bytes).unwrap();
        assert_eq!(d, digest_bytes(bytes));
        assert!(cache.has_object(&d));
        assert_eq!(cache.get_object(&d).unwrap(), bytes);
        let hex = d.to_string();
        let path = object_path(&cache, &d);
        assert_eq!(path, cache.root().join("objects").join(&hex[..2]).join(&hex[2..]));
        assert_eq!(fs::read(&path).unwrap(), bytes);
    }
    assert!(tmp_files(cache.root()).is_empty(), "writes leave no temporary files");
}

#[test]
fn put_object_is_idempotent() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let a = cache.put_object(b"same").unwrap();
    let b = cache.put_object(b"same").unwrap();
    assert_eq!(a, b);
    assert_eq!(cache.verify().unwrap().objects, 1);
    // Concurrent writers of one object all succeed and leave one intact object.
    std::thread::scope(|s| {
        for _ in 0..8 {
            s.spawn(|| cache.put_object(&[7u8; 300_000]).unwrap());
        }
    });
    assert_eq!(cache.get_object(&digest_bytes(&[7u8; 300_000])).unwrap(), vec![7u8; 300_000]);
    assert!(cache.verify().unwrap().is_clean());
}

#[test]
fn missing_object_is_its_own_error() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let d = digest_bytes(b"never stored");
    assert!(!cache.has_object(&d));
    match cache.get_object(&d) {
        Err(CacheError::MissingObject { digest, path }) => {
            assert_eq!(digest, d);
            assert_eq!(path, object_path(&cache, &d));
        }
        other => panic!("expected MissingObject, got {other:?}"),
    }
}

#[test]
fn corrupt_object_is_detected_removed_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let d = cache.put_object(b"precious bytes").unwrap();
    let path = object_path(&cache, &d);
    flip_byte(&path, 3);
    match cache.get_object(&d) {
        Err(CacheError::Corrupt { digest, path: p }) => {
            assert_eq!(digest, d);
            assert_eq!(p, path);
        }
        other => panic!("expected Corrupt, got {other:?}"),
    }
    assert!(!cache.has_object(&d), "a corrupt object is discarded");
    // Recomputing stores it again.
    assert_eq!(cache.put_object(b"precious bytes").unwrap(), d);
    assert_eq!(cache.get_object(&d).unwrap(), b"precious bytes");
}

#[test]
fn corrupt_object_error_names_path() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let d = cache.put_object(b"abc").unwrap();
    flip_byte(&object_path(&cache, &d), 0);
    let message = cache.get_object(&d).unwrap_err().to_string();
    assert!(message.contains(&d.to_string()), "{message}");
    assert!(message.contains(&object_path(&cache, &d).display().to_string()), "{message}");
}

#[test]
fn verify_reports_corrupt_missing_unparsable_and_stray() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let a = cache.put_object(b"a").unwrap();
    let b = cache.put_object(&vec![9u8; 2_000_000]).unwrap();
    let c = cache.put_object(b"c").unwrap();
    let (k1, k2, k3) = (digest_bytes(b"k1"), digest_bytes(b"k2"), digest_bytes(b"k3"));
    cache.put_entry(&k1, &entry(&[("x", a), ("y", b)])).unwrap();
    cache.put_entry(&k2, &entry(&[("z", c)])).unwrap();
    cache.put_entry(&k3, &entry(&[("z", c)])).unwrap();
    let clean = cache.verify().unwrap();
    assert!(clean.is_clean(), "{clean:?}");
    assert_eq!((clean.objects, clean.entries, clean.bytes), (3, 3, 2_000_002));

    flip_byte(&object_path(&cache, &b), 1_999_999);
    fs::remove_file(object_path(&cache, &c)).unwrap();
    let k3_path = entry_path(&cache, &k3);
    let text = fs::read(&k3_path).unwrap();
    fs::write(&k3_path, &text[..text.len() / 2]).unwrap();
    fs::write(cache.root().join("objects").join("zz"), b"?").unwrap();

    let report = cache.verify().unwrap();
    assert!(!report.is_clean());
    assert_eq!(report.corrupt.len(), 1);
    assert_eq!(report.corrupt[0].digest, b);
    assert_eq!(report.unparsable, vec![k3_path]);
    assert_eq!(report.missing.len(), 1);
    assert_eq!(
        (report.missing[0].key, report.missing[0].port.as_str(), report.missing[0].digest),
        (k2, "z", c)
    );
    assert_eq!(report.stray, vec![cache.root().join("objects").join("zz")]);
    // The corrupt object was discarded, so the next read asks for a recomputation.
    assert!(!cache.has_object(&b));
    // A truncated entry counts as absent, never as an error.
    assert_eq!(cache.get_entry(&k3).unwrap(), None);
    assert_eq!(cache.entries().unwrap().iter().map(|(k, _)| *k).collect::<Vec<_>>(), {
        let mut keys = vec![k1, k2];
        keys.sort();
        keys
    });
}

#[test]
fn entries_round_trip_and_come_after_objects() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let key = digest_bytes(b"key");
    assert_eq!(cache.get_entry(&key).unwrap(), None);
    let absent = digest_bytes(b"not stored");
    match cache.put_entry(&key, &entry(&[("out", absent)])) {
        Err(CacheError::EntryBeforeObjects { key: k, port, digest }) => {
            assert_eq!((k, port.as_str(), digest), (key, "out", absent));
        }
        other => panic!("expected EntryBeforeObjects, got {other:?}"),
    }
    assert_eq!(cache.get_entry(&key).unwrap(), None, "a refused entry is not written");
    let d = cache.put_object(b"out").unwrap();
    let e = entry(&[("out", d)]);
    cache.put_entry(&key, &e).unwrap();
    assert_eq!(cache.get_entry(&key).unwrap(), Some(e.clone()));
    assert!(cache.has_outputs(&e));
    // The stored JSON names digests in hex, readable by people and other tools.
    let json: serde_json::Value =
        serde_json::from_slice(&fs::read(entry_path(&cache, &key)).unwrap()).unwrap();
    assert_eq!(json["outputs"]["out"], serde_json::Value::String(d.to_string()));
    // Replacing an entry keeps the latest.
    let mut later = e.clone();
    later.seconds = 2.0;
    cache.put_entry(&key, &later).unwrap();
    assert_eq!(cache.get_entry(&key).unwrap().unwrap().seconds, 2.0);
}

#[test]
fn non_finite_duration_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let mut e = entry(&[]);
    e.seconds = f64::NAN;
    assert!(matches!(
        cache.put_entry(&digest_bytes(b"k"), &e),
        Err(CacheError::InvalidEntry { .. })
    ));
}

#[test]
fn garbage_entry_counts_as_absent() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let key = digest_bytes(b"k");
    let path = entry_path(&cache, &key);
    fs::create_dir_all(path.parent().unwrap()).unwrap();
    for junk in [&b""[..], b"{", b"\xff\xfe", b"{\"outputs\": 3}", b"null"] {
        fs::write(&path, junk).unwrap();
        assert_eq!(cache.get_entry(&key).unwrap(), None);
        assert!(cache.entry_is_damaged(&key).unwrap(), "{junk:?}");
    }
    // An absent entry and an intact one are not damaged.
    fs::remove_file(&path).unwrap();
    assert!(!cache.entry_is_damaged(&key).unwrap());
    let d = cache.put_object(b"out").unwrap();
    cache.put_entry(&key, &entry(&[("out", d)])).unwrap();
    assert!(!cache.entry_is_damaged(&key).unwrap());
}

#[test]
fn object_sizes_are_read_without_the_objects() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let d = cache.put_object(&[7u8; 1234]).unwrap();
    assert_eq!(cache.object_size(&d), Some(1234));
    assert_eq!(cache.object_size(&digest_bytes(b"absent")), None);
    assert_eq!(cache.object_size(&cache.put_object(b"").unwrap()), Some(0));
}

#[test]
fn refs_round_trip_with_awkward_names() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let names =
        ["grasp/pg", "grasp/pg.", "../../etc/passwd", "", "ünïcode stage", &"x/".repeat(300)];
    for (i, name) in names.iter().enumerate() {
        assert_eq!(cache.get_ref(name).unwrap(), None);
        cache.put_ref(name, &digest_bytes(&[i as u8])).unwrap();
    }
    for (i, name) in names.iter().enumerate() {
        assert_eq!(cache.get_ref(name).unwrap(), Some(digest_bytes(&[i as u8])), "{name}");
    }
    cache.put_ref("grasp/pg", &digest_bytes(b"new")).unwrap();
    assert_eq!(cache.get_ref("grasp/pg").unwrap(), Some(digest_bytes(b"new")));
    assert_eq!(fs::read_dir(cache.root().join("refs")).unwrap().count(), names.len());
}

#[test]
fn layout_version_is_written_and_newer_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("c");
    drop(Cache::open(&root).unwrap());
    assert_eq!(
        fs::read_to_string(root.join("VERSION")).unwrap().trim(),
        cache::LAYOUT_VERSION.to_string()
    );
    drop(Cache::open(&root).unwrap());

    fs::write(root.join("VERSION"), "999\n").unwrap();
    let err = Cache::open(&root).unwrap_err();
    assert!(matches!(err, CacheError::NewerLayout { found: 999, .. }), "{err:?}");
    assert!(err.to_string().contains("999"), "{err}");

    // A newer cache is left untouched.
    let newer = dir.path().join("newer");
    fs::create_dir(&newer).unwrap();
    fs::write(newer.join("VERSION"), "2").unwrap();
    assert!(matches!(Cache::open(&newer), Err(CacheError::NewerLayout { found: 2, .. })));
    assert_eq!(fs::read_dir(&newer).unwrap().count(), 1);

    fs::write(root.join("VERSION"), "banana").unwrap();
    assert!(matches!(Cache::open(&root), Err(CacheError::BadLayout { .. })));
}

#[test]
fn open_on_a_file_names_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("not-a-dir");
    fs::write(&file, b"x").unwrap();
    let err = Cache::open(&file).unwrap_err();
    assert!(matches!(err, CacheError::Io { .. }), "{err:?}");
    assert!(err.to_string().contains("not-a-dir"), "{err}");
}

#[test]
fn open_removes_stale_temp_files_only_when_alone() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("c");
    drop(Cache::open(&root).unwrap());
    fs::write(root.join("tmp").join("w-stale"), b"half").unwrap();
    fs::create_dir(root.join("tmp").join("w-dir")).unwrap();

    let first = Cache::open(&root).unwrap();
    assert!(tmp_files(&root).is_empty());
    // While `first` is open, a second open must not touch temporary files: they may be
    // another writer's work in progress.
    fs::write(root.join("tmp").join("w-in-flight"), b"half").unwrap();
    let second = Cache::open(&root).unwrap();
    assert_eq!(tmp_files(&root), vec!["w-in-flight".to_string()]);
    assert_eq!(second.verify().unwrap().temp_files, 1);
    drop(first);
    drop(second);
    drop(Cache::open(&root).unwrap());
    assert!(tmp_files(&root).is_empty());
}

#[test]
fn key_locks_exclude_threads() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let key = digest_bytes(b"k");
    let held = cache.lock_key(&key).unwrap();
    assert!(cache.try_lock_key(&key).unwrap().is_none());
    assert!(cache.try_lock_key(&digest_bytes(b"other")).unwrap().is_some());
    drop(held);
    assert!(cache.try_lock_key(&key).unwrap().is_some());

    // Many threads incrementing a shared counter file under the lock lose no update.
    let counter = dir.path().join("counter");
    fs::write(&counter, "0").unwrap();
    std::thread::scope(|s| {
        for _ in 0..4 {
            s.spawn(|| {
                for _ in 0..25 {
                    let _lock = cache.lock_key(&key).unwrap();
                    let n: u32 = fs::read_to_string(&counter).unwrap().parse().unwrap();
                    std::thread::yield_now();
                    fs::write(&counter, (n + 1).to_string()).unwrap();
                }
            });
        }
    });
    assert_eq!(fs::read_to_string(&counter).unwrap(), "100");
}

#[test]
fn partial_states_round_trip_are_replaced_and_read_as_absent_when_damaged() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let key = digest_bytes(b"a stage run");
    assert_eq!(cache.get_partial(&key).unwrap(), None);
    cache.put_partial(&key, b"after 3 steps").unwrap();
    cache.put_partial(&key, b"after 4 steps\nwith a newline").unwrap();
    assert_eq!(
        cache.get_partial(&key).unwrap().as_deref(),
        Some(&b"after 4 steps\nwith a newline"[..])
    );
    assert!(tmp_files(dir.path()).is_empty(), "{:?}", tmp_files(dir.path()));
    let path = partial_path(&cache, &key);
    assert!(path.starts_with(dir.path().join("partial")), "{}", path.display());
    flip_byte(&path, 70);
    assert_eq!(cache.get_partial(&key).unwrap(), None, "a damaged state reads as absent");
    assert!(!path.exists(), "and is removed");
    cache.put_partial(&key, b"state").unwrap();
    fs::write(&path, b"no digest line").unwrap();
    assert_eq!(cache.get_partial(&key).unwrap(), None);
    cache.put_partial(&key, b"state").unwrap();
    cache.remove_partial(&key).unwrap();
    cache.remove_partial(&key).unwrap();
    assert_eq!(cache.get_partial(&key).unwrap(), None);
    assert!(cache.verify().unwrap().is_clean(), "partial states are not stray files");
}

#[test]
fn verify_counts_partial_states_and_reports_damaged_and_stray_ones() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let (k1, k2) = (digest_bytes(b"k1"), digest_bytes(b"k2"));
    cache.put_partial(&k1, b"after 3 steps").unwrap();
    cache.put_partial(&k2, &vec![7u8; 100_000]).unwrap();
    let clean = cache.verify().unwrap();
    assert!(clean.is_clean(), "{clean:?}");
    assert_eq!(clean.partials, 2);

    flip_byte(&partial_path(&cache, &k2), 90_000);
    let stray = cache.root().join("partial").join("notes.txt");
    fs::write(&stray, b"?").unwrap();
    let report = cache.verify().unwrap();
    assert!(!report.is_clean());
    assert_eq!(report.partials, 1);
    assert_eq!(report.damaged_partials, vec![partial_path(&cache, &k2)]);
    assert_eq!(report.stray, vec![stray]);
    // verify leaves it; the next read of the key discards it.
    assert!(partial_path(&cache, &k2).exists());
    assert_eq!(cache.get_partial(&k2).unwrap(), None);
    assert!(!partial_path(&cache, &k2).exists());
    assert_eq!(cache.get_partial(&k1).unwrap().as_deref(), Some(&b"after 3 steps"[..]));
}

#[test]
fn gc_removes_the_partial_states_of_keys_it_does_not_keep() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let (kept, dropped) = (digest_bytes(b"kept"), digest_bytes(b"dropped"));
    cache.put_partial(&kept, &[7u8; 300]).unwrap();
    cache.put_partial(&dropped, &[8u8; 200]).unwrap();
    let stray = dir.path().join("partial").join("not-a-key.state");
    fs::write(&stray, b"x").unwrap();
    let keep = BTreeSet::from([kept]);
    let dry = cache.gc(&keep, true).unwrap();
    assert_eq!(dry.partials_removed, 2);
    assert_eq!(dry.bytes_freed, (65 + 200) + 1);
    assert!(cache.get_partial(&dropped).unwrap().is_some(), "a dry run deletes nothing");
    let real = cache.gc(&keep, false).unwrap();
    assert_eq!(real.partials_removed, 2);
    assert_eq!(cache.get_partial(&kept).unwrap(), Some(vec![7u8; 300]));
    assert_eq!(cache.get_partial(&dropped).unwrap(), None);
    assert!(!stray.exists());
}

#[test]
fn gc_keeps_what_kept_entries_need() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let shared = cache.put_object(b"shared").unwrap();
    let only_old = cache.put_object(&[1u8; 1000]).unwrap();
    let only_new = cache.put_object(b"new").unwrap();
    let orphan = cache.put_object(&[2u8; 500]).unwrap();
    let (old, new) = (digest_bytes(b"old"), digest_bytes(b"new"));
    cache.put_entry(&old, &entry(&[("a", shared), ("b", only_old)])).unwrap();
    cache.put_entry(&new, &entry(&[("a", shared), ("b", only_new)])).unwrap();
    cache.put_ref("p/s", &new).unwrap();
    cache.put_ref("p/t", &old).unwrap();
    drop(cache.lock_key(&old).unwrap());
    let keep = BTreeSet::from([new]);

    let old_entry_len = fs::metadata(entry_path(&cache, &old)).unwrap().len();
    let dry = cache.gc(&keep, true).unwrap();
    assert!(dry.dry_run);
    assert_eq!(
        (dry.entries_kept, dry.entries_removed, dry.objects_kept, dry.objects_removed),
        (1, 1, 2, 2)
    );
    assert_eq!(dry.refs_removed, 1);
    assert_eq!(dry.bytes_freed, 1000 + 500 + old_entry_len);
    assert!(
        cache.has_object(&orphan) && cache.get_entry(&old).unwrap().is_some(),
        "a dry run deletes nothing"
    );

    let real = cache.gc(&keep, false).unwrap();
    assert_eq!(real, cache::GcReport { dry_run: false, ..dry });
    assert!(!cache.has_object(&orphan) && !cache.has_object(&only_old));
    assert!(cache.has_object(&shared) && cache.has_object(&only_new));
    assert_eq!(cache.get_entry(&old).unwrap(), None);
    assert!(cache.get_entry(&new).unwrap().is_some());
    assert_eq!(cache.get_ref("p/s").unwrap(), Some(new));
    assert_eq!(cache.get_ref("p/t").unwrap(), None);
    assert!(cache.verify().unwrap().is_clean());
    // Key lock files are gone; only the gc guard stays.
    let locks: Vec<_> =
        fs::read_dir(cache.root().join("locks")).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(locks, vec!["gc.lock"]);
    // Nothing left to collect.
    assert_eq!(cache.gc(&keep, false).unwrap().bytes_freed, 0);
}

#[test]
fn gc_waits_for_key_lock_holders() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let key = digest_bytes(b"in progress");
    let lock = cache.lock_key(&key).unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::scope(|s| {
        s.spawn(|| {
            let report = cache.gc(&BTreeSet::new(), false).unwrap();
            tx.send(report).unwrap();
        });
        // While the key is locked, its writer stores an object and then its entry.
        let d = cache.put_object(b"fresh output").unwrap();
        std::thread::sleep(std::time::Duration::from_millis(50));
        assert!(rx.try_recv().is_err(), "gc must wait for the key lock");
        cache.put_entry(&key, &entry(&[("out", d)])).unwrap();
        drop(lock);
        let report = rx.recv().unwrap();
        // gc ran after the entry existed; with nothing kept it then removed both.
        assert_eq!((report.entries_removed, report.objects_removed), (1, 1));
    });
}

/// Many openers racing on a fresh folder all succeed: the one that cleans `tmp/` must not delete
/// another's half-written `VERSION` (a race CI once hit between two `pipeline run`s).
#[test]
fn concurrent_opens_of_a_fresh_cache_all_succeed() {
    for round in 0..20 {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join(format!("cache-{round}"));
        let barrier = std::sync::Barrier::new(8);
        std::thread::scope(|s| {
            let handles: Vec<_> = (0..8)
                .map(|_| {
                    s.spawn(|| {
                        barrier.wait();
                        Cache::open(&root).map(|_| ())
                    })
                })
                .collect();
            for h in handles {
                h.join().unwrap().unwrap();
            }
        });
        let version = std::fs::read_to_string(root.join("VERSION")).unwrap();
        assert_eq!(version.trim(), cache::LAYOUT_VERSION.to_string());
        assert!(tmp_files(&root).is_empty(), "{:?}", tmp_files(&root));
    }
}

#[test]
fn the_folder_is_a_store_with_exclusive_leases() {
    use cache::Store;
    use std::sync::Arc;
    let dir = tempfile::tempdir().unwrap();
    let store: Arc<dyn Store> = Arc::new(Cache::open(dir.path()).unwrap());
    let d = store.put_object(b"through the trait").unwrap();
    assert!(store.has_object(&d).unwrap());
    assert_eq!(store.get_object(&d).unwrap(), b"through the trait");
    let key = digest_bytes(b"key");
    store.put_entry(&key, &entry(&[("out", d)])).unwrap();
    let e = store.get_entry(&key).unwrap().unwrap();
    assert!(store.has_outputs(&e).unwrap());
    assert!(!store.has_partial(&key).unwrap());
    let lease = store.lease(&key).unwrap();
    store.put_partial(&key, b"halfway").unwrap();
    assert!(store.has_partial(&key).unwrap());
    assert_eq!(store.get_partial(&key).unwrap().as_deref(), Some(&b"halfway"[..]));
    // While the lease lives, nobody else gets the key.
    let other = Cache::open(dir.path()).unwrap();
    assert!(other.try_lock_key(&key).unwrap().is_none());
    drop(lease);
    assert!(other.try_lock_key(&key).unwrap().is_some());
    store.remove_partial(&key).unwrap();
    assert!(!store.has_partial(&key).unwrap());
}

#[test]
fn streamed_objects_are_the_objects_put_whole() {
    use std::io::{Read, Write};
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let big: Vec<u8> =
        (0..3_000_017u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect();
    for bytes in [&b""[..], b"hello", &big] {
        // Written in uneven pieces, some larger than the writer's buffer.
        let mut w = cache.object_writer().unwrap();
        let mut rest = bytes;
        for size in [1usize, 7, 1 << 20, 3 << 20].iter().cycle() {
            if rest.is_empty() {
                break;
            }
            let (head, tail) = rest.split_at((*size).min(rest.len()));
            w.write_all(head).unwrap();
            rest = tail;
        }
        assert_eq!(w.len(), bytes.len() as u64);
        assert!(!tmp_files(cache.root()).is_empty(), "written to tmp/ first");
        let d = w.commit().unwrap();
        assert_eq!(d, digest_bytes(bytes));
        assert_eq!(cache.get_object(&d).unwrap(), bytes);
        let mut back = Vec::new();
        cache.open_object(&d).unwrap().read_to_end(&mut back).unwrap();
        assert_eq!(back, bytes);
        // Committing an object that is already stored keeps it and leaves nothing behind.
        let mut again = cache.object_writer().unwrap();
        again.write_all(bytes).unwrap();
        assert_eq!(again.commit().unwrap(), d);
        assert!(tmp_files(cache.root()).is_empty(), "commits leave no temporary files");
    }
    // A writer dropped before its commit leaves neither an object nor a temporary file.
    let mut w = cache.object_writer().unwrap();
    w.write_all(b"never stored").unwrap();
    drop(w);
    assert!(tmp_files(cache.root()).is_empty());
    assert!(!cache.has_object(&digest_bytes(b"never stored")));
    assert!(cache.verify().unwrap().is_clean());
}

#[test]
fn open_object_checks_the_content_like_get_object() {
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let bytes: Vec<u8> = (0..2_500_000u32).map(|i| (i % 251) as u8).collect();
    let d = cache.put_object(&bytes).unwrap();
    flip_byte(&object_path(&cache, &d), 2_000_000);
    match cache.open_object(&d) {
        Err(CacheError::Corrupt { digest, path }) => {
            assert_eq!(digest, d);
            assert_eq!(path, object_path(&cache, &d));
        }
        other => panic!("expected corrupt, got {other:?}"),
    }
    assert!(!cache.has_object(&d), "the corrupt object is removed");
    assert!(matches!(cache.open_object(&d), Err(CacheError::MissingObject { .. })));
}
