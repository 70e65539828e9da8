//! Time the CSG prior: `cargo run --release -p geometry --example bench_csg -- [COUNT] [RESOLUTION]`.
//! Prints one JSON object: objects, seconds, objects per second, threads, mean occupied voxels,
//! and the same count on one thread for comparison.

use std::time::Instant;

use geometry::csg::{objects, CsgConfig};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let count: u32 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(10_000);
    let resolution: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(32);
    let config = CsgConfig { resolution, ..CsgConfig::default() };
    let ids: Vec<u32> = (0..count).collect();
    let start = Instant::now();
    let grids = objects(&config, 7, &ids);
    let seconds = start.elapsed().as_secs_f64();
    let occupied: usize = grids.iter().map(|g| g.as_slice().iter().filter(|&&b| b).count()).sum();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let start = Instant::now();
    let serial = pool.install(|| objects(&config, 7, &ids));
    let serial_seconds = start.elapsed().as_secs_f64();
    assert_eq!(serial, grids, "thread count changed the prior");
    let report = serde_json::json!({
        "bench": "csg_prior",
        "objects": count,
        "resolution": resolution,
        "threads": rayon::current_num_threads(),
        "seconds": seconds,
        "objects_per_second": count as f64 / seconds,
        "seconds_one_thread": serial_seconds,
        "mean_occupied_voxels": occupied as f64 / count as f64,
    });
    println!("{report}");
}
