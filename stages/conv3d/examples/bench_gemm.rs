//! Single-threaded `gemm` throughput at the shapes the conv3d kernels use, in GFLOP per
//! CPU-second of the calling thread (robust to a loaded machine).
//!
//! `cargo run --release -p conv3d --example bench_gemm`

use std::time::Instant;

/// CPU time of this thread in seconds, from `/proc/thread-self/schedstat` (Linux).
fn thread_cpu_s() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse::<f64>().ok()))
        .map(|ns| ns * 1e-9)
        .unwrap_or(f64::NAN)
}

fn main() {
    // (m, n, k, lhs row-major?, rhs row-major?) as in conv_fwd, conv_bwd_data, conv_bwd_weight.
    let cases = [
        ("fwd W·col", 128, 512, 128, true, true),
        ("fwd W·col k4096", 128, 512, 4096, true, true),
        ("data Wt·dy", 128, 512, 128, false, true),
        ("weight dy·colT", 128, 128, 512, true, false),
        ("square 512", 512, 512, 512, true, true),
    ];
    for (name, m, n, k, lrow, rrow) in cases {
        let a: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.1).collect();
        let mut c = vec![0f32; m * n];
        let (lrs, lcs) = if lrow { (k as isize, 1) } else { (1, m as isize) };
        let (rrs, rcs) = if rrow { (n as isize, 1) } else { (1, k as isize) };
        let reps = (2e9 / (2.0 * (m * n * k) as f64)).ceil() as usize;
        let (t0, c0) = (Instant::now(), thread_cpu_s());
        for _ in 0..reps {
            unsafe {
                gemm::gemm(
                    m,
                    n,
                    k,
                    c.as_mut_ptr(),
                    1,
                    n as isize,
                    false,
                    a.as_ptr(),
                    lcs,
                    lrs,
                    b.as_ptr(),
                    rcs,
                    rrs,
                    0.0,
                    1.0,
                    false,
                    false,
                    false,
                    gemm::Parallelism::None,
                )
            };
        }
        let (wall, cpu) = (t0.elapsed().as_secs_f64(), thread_cpu_s() - c0);
        let flop = 2.0 * (m * n * k * reps) as f64;
        println!(
            "{}",
            serde_json::json!({"case": name, "m": m, "n": n, "k": k,
                "gflops_per_cpu_s": flop / cpu * 1e-9, "gflops_per_wall_s": flop / wall * 1e-9})
        );
    }
}
