//! Hashing and store throughput on a 1 GiB artifact, with Python's `hashlib.md5` (what DVC
//! uses) timed on the same bytes in the same run. Prints one JSON object.
//!
//! ```text
//! cargo run --release -p cache --example bench_hash [-- --mib 1024 --dir /tmp]
//! ```
//!
//! Each measurement is the best of three. `put_object` includes writing the file, `fsync` and
//! rename; `get_object` includes reading the file (from the page cache) and verifying its digest.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use cache::{digest_bytes, Cache};

const REPEATS: usize = 3;

fn best_seconds(mut f: impl FnMut()) -> f64 {
    (0..REPEATS)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let mut mib = 1024usize;
    let mut dir = std::env::temp_dir();
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--mib" => {
                mib = args.next().and_then(|v| v.parse().ok()).expect("--mib takes a number")
            }
            "--dir" => dir = PathBuf::from(args.next().expect("--dir takes a folder")),
            other => panic!("unknown argument `{other}` (expected --mib N or --dir PATH)"),
        }
    }
    let len = mib << 20;
    let gb = len as f64 / 1e9;

    // Incompressible pseudo-random content, fixed by a seed.
    let mut data = vec![0u8; len];
    blake3::Hasher::new_derive_key("pipeline bench_hash").finalize_xof().fill(&mut data);

    let mut digest = digest_bytes(&data);
    let digest_s = best_seconds(|| digest = digest_bytes(std::hint::black_box(&data)));
    let serial_s = best_seconds(|| {
        std::hint::black_box(blake3::hash(std::hint::black_box(&data)));
    });

    let work =
        tempfile::Builder::new().prefix("bench_hash").tempdir_in(&dir).expect("temporary folder");
    let cache = Cache::open(&work.path().join("cache")).expect("open cache");
    let put_s = best_seconds(|| {
        // Remove the object first, so that every repeat really writes it.
        let _ = std::fs::remove_file(object_path(&cache, &digest));
        assert_eq!(cache.put_object(&data).expect("put_object"), digest);
    });
    let get_s = best_seconds(|| {
        let bytes = cache.get_object(&digest).expect("get_object");
        assert_eq!(bytes.len(), len);
    });

    // Python's md5 on the same bytes, read into memory first and timed around hashing alone.
    let object = object_path(&cache, &digest);
    drop(data);
    let script = format!(
        "import hashlib, time\n\
         data = open({path:?}, 'rb').read()\n\
         times = []\n\
         for _ in range({REPEATS}):\n\
         \x20   start = time.perf_counter()\n\
         \x20   hashlib.md5(data).hexdigest()\n\
         \x20   times.append(time.perf_counter() - start)\n\
         print(min(times))\n",
        path = object.display().to_string()
    );
    let md5_s = Command::new("python3")
        .args(["-c", &script])
        .output()
        .ok()
        .filter(|out| out.status.success())
        .and_then(|out| String::from_utf8_lossy(&out.stdout).trim().parse::<f64>().ok());

    let threads = rayon::current_num_threads();
    // Other work on the machine slows every number here alike; the ratio stays meaningful.
    let load = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .map(|l| l.split_whitespace().take(3).collect::<Vec<_>>().join(" "));
    let report = serde_json::json!({
        "bench": "hash",
        "bytes": len,
        "threads": threads,
        "loadavg": load,
        "digest": digest.to_string(),
        "digest_bytes_gb_per_s": gb / digest_s,
        "blake3_single_thread_gb_per_s": gb / serial_s,
        "put_object_gb_per_s": gb / put_s,
        "get_object_gb_per_s": gb / get_s,
        "python_md5_gb_per_s": md5_s.map(|s| gb / s),
        "digest_bytes_over_md5": md5_s.map(|s| s / digest_s),
        "seconds": {
            "digest_bytes": digest_s,
            "blake3_single_thread": serial_s,
            "put_object": put_s,
            "get_object": get_s,
            "python_md5": md5_s,
        },
    });
    println!("{}", serde_json::to_string_pretty(&report).expect("json"));
}

/// Where the cache's documented layout keeps an object: `objects/ab/cdef…`.
fn object_path(cache: &Cache, d: &cache::Digest) -> std::path::PathBuf {
    let hex = d.to_hex();
    cache.root().join("objects").join(&hex[..2]).join(&hex[2..])
}
