//! The cache across processes: key locks exclude other processes and die with their holder, and
//! a writer killed with SIGKILL at random moments never leaves the cache invalid.
//!
//! Child processes are this test binary run again with `CACHE_TEST_ROLE` set, executing one of
//! the `role_*` tests, which act as a child when the variable is set and otherwise check the same
//! code path in-process.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use cache::{digest_bytes, Cache, Digest, Entry};

const ROLE: &str = "CACHE_TEST_ROLE";
const ROOT: &str = "CACHE_TEST_ROOT";

fn spawn_role(role: &str, root: &Path) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .args([role, "--exact", "--nocapture", "--test-threads=1"])
        .env(ROLE, role)
        .env(ROOT, root)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap()
}

fn child_root(role: &str) -> Option<PathBuf> {
    (std::env::var(ROLE).ok()? == role).then(|| PathBuf::from(std::env::var(ROOT).unwrap()))
}

fn wait_for(path: &Path, child: &mut Child) {
    let start = Instant::now();
    while !path.exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "child exited before writing {}",
            path.display()
        );
        assert!(start.elapsed() < Duration::from_secs(60), "child never wrote {}", path.display());
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn key() -> Digest {
    digest_bytes(b"the contended key")
}

/// Child: takes the key lock, says so, holds it a moment, says it releases, releases, then waits
/// to be killed (or, with `hold_forever`, holds the lock until killed).
fn hold_lock(root: &Path, hold_forever: bool) {
    let cache = Cache::open(root).unwrap();
    let lock = cache.lock_key(&key()).unwrap();
    std::fs::write(root.join("locked"), b"").unwrap();
    if hold_forever {
        loop {
            std::thread::sleep(Duration::from_secs(1));
        }
    }
    std::thread::sleep(Duration::from_millis(200));
    std::fs::write(root.join("releasing"), b"").unwrap();
    drop(lock);
    std::thread::sleep(Duration::from_secs(30));
}

#[test]
fn role_lock_holder() {
    if let Some(root) = child_root("role_lock_holder") {
        hold_lock(&root, false);
        return;
    }
    // In-process: the lock is exclusive while held and free after.
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let lock = cache.lock_key(&key()).unwrap();
    assert!(cache.try_lock_key(&key()).unwrap().is_none());
    drop(lock);
    assert!(cache.try_lock_key(&key()).unwrap().is_some());
}

#[test]
fn role_lock_hog() {
    if let Some(root) = child_root("role_lock_hog") {
        hold_lock(&root, true);
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    let _lock = cache.lock_key(&key()).unwrap();
    assert!(Cache::open(dir.path()).unwrap().try_lock_key(&key()).unwrap().is_none());
}

#[test]
fn key_lock_excludes_another_process() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("c");
    drop(Cache::open(&root).unwrap());
    let mut child = spawn_role("role_lock_holder", &root);
    wait_for(&root.join("locked"), &mut child);
    let cache = Cache::open(&root).unwrap();
    assert!(cache.try_lock_key(&key()).unwrap().is_none(), "another process holds it");
    assert!(cache.try_lock_key(&digest_bytes(b"another key")).unwrap().is_some());
    let lock = cache.lock_key(&key()).unwrap();
    assert!(
        root.join("releasing").exists(),
        "the lock was granted only after the child released it"
    );
    drop(lock);
    child.kill().unwrap();
    child.wait().unwrap();
}

#[test]
fn killed_holder_releases_its_lock() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("c");
    drop(Cache::open(&root).unwrap());
    let mut child = spawn_role("role_lock_hog", &root);
    wait_for(&root.join("locked"), &mut child);
    let cache = Cache::open(&root).unwrap();
    assert!(cache.try_lock_key(&key()).unwrap().is_none());
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    // The operating system released the dead holder's lock: this does not block.
    assert!(cache.try_lock_key(&key()).unwrap().is_some());
    let _lock = cache.lock_key(&key()).unwrap();
}

/// The work of the writer that gets killed: round `i` stores a few objects of varied sizes (some
/// large, so that kills land inside writes), then an entry naming them, then a ref.
fn write_round(cache: &Cache, i: u64) {
    let mut outputs = BTreeMap::new();
    for port in 0..3u64 {
        let len = [10usize, 70_000, 3 << 20][port as usize] + (i as usize % 97);
        let seed = blake3::hash(&[i.to_le_bytes(), port.to_le_bytes()].concat());
        let mut bytes = vec![0u8; len];
        blake3::Hasher::new_keyed(seed.as_bytes()).finalize_xof().fill(&mut bytes);
        outputs.insert(format!("p{port}"), cache.put_object(&bytes).unwrap());
    }
    let key = digest_bytes(&i.to_le_bytes());
    let _lock = cache.lock_key(&key).unwrap();
    let entry = Entry {
        key_document: serde_json::json!({ "round": i }),
        outputs,
        seconds: 0.0,
        finished_unix: 0,
        versions: BTreeMap::new(),
    };
    cache.put_entry(&key, &entry).unwrap();
    cache.put_ref("writer/last", &key).unwrap();
}

#[test]
fn role_writer() {
    if let Some(root) = child_root("role_writer") {
        let cache = Cache::open(&root).unwrap();
        // Each child starts where the entries end, so that killed runs make progress.
        let start = cache.entries().unwrap().len() as u64;
        for i in start.. {
            write_round(&cache, i);
        }
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::open(dir.path()).unwrap();
    for i in 0..3 {
        write_round(&cache, i);
    }
    let report = cache.verify().unwrap();
    assert!(report.is_clean() && report.entries == 3 && report.objects == 9, "{report:?}");
}

#[test]
fn sigkill_at_random_moments_leaves_a_valid_cache() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("c");
    let mut entries_seen = 0;
    for round in 0u64..12 {
        let mut child = spawn_role("role_writer", &root);
        // Kill after a pseudo-random delay (fixed per round) between 30 and 250 ms after start.
        let delay = 30 + u64::from(blake3::hash(&round.to_le_bytes()).as_bytes()[0]) * 220 / 255;
        std::thread::sleep(Duration::from_millis(delay));
        assert!(child.try_wait().unwrap().is_none(), "the writer died on its own");
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();

        let cache = Cache::open(&root).unwrap();
        let temp: Vec<_> = std::fs::read_dir(root.join("tmp"))
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .filter(|n| n != ".active")
            .collect();
        assert!(temp.is_empty(), "round {round}: open left temporary files {temp:?}");
        let report = cache.verify().unwrap();
        assert!(report.is_clean(), "round {round}: {report:?}");
        // Every readable entry's outputs are whole and correct.
        let entries = cache.entries().unwrap();
        for (_, entry) in &entries {
            for digest in entry.outputs.values() {
                assert_eq!(digest_bytes(&cache.get_object(digest).unwrap()), *digest);
            }
        }
        if let Some(last) = cache.get_ref("writer/last").unwrap() {
            assert!(
                cache.get_entry(&last).unwrap().is_some(),
                "the ref is written after its entry"
            );
        }
        assert!(entries.len() >= entries_seen, "no entry is ever lost");
        entries_seen = entries.len();
    }
    assert!(entries_seen > 0, "the writers made progress between kills");
}
