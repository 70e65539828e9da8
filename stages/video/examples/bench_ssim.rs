//! SSIM (and PSNR) of 10,000 pairs of 64×64 RGB frames against scikit-image's
//! `structural_similarity` (+ `peak_signal_noise_ratio`) in the same run:
//! `cargo run --release -p video --example bench_ssim -- [PAIRS] [PYTHON]`.
//!
//! The pairs are consecutive frames of `push_sim` sequences (what `video_metrics` compares),
//! written to a temporary raw file that an embedded Python script reads. Our side runs on a
//! 1-thread and a 2-thread rayon pool; scikit-image is single-threaded. Prints one JSON object
//! with the CPU and wall times, the per-core ratio and the largest difference of the values.

use std::io::Write;
use std::process::Command;
use std::time::Instant;

use rayon::prelude::*;
use video::metrics::{psnr, Ssim};
use video::sim::{simulate_many, SimConfig};

const PYTHON: &str = r#"
import json, sys, time, numpy as np
from skimage.metrics import structural_similarity, peak_signal_noise_ratio
path, pairs = sys.argv[1], int(sys.argv[2])
data = np.fromfile(path, dtype=np.uint8).reshape(pairs, 2, 64, 64, 3)
c0, t0 = time.process_time(), time.perf_counter()
out = []
for a, b in data:
    x = a.astype(np.float64) / 255.0
    y = b.astype(np.float64) / 255.0
    s = structural_similarity(x, y, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1.0, channel_axis=-1)
    p = peak_signal_noise_ratio(x, y, data_range=1.0)
    out.append([float(s), float(p)])
cpu, wall = time.process_time() - c0, time.perf_counter() - t0
print(json.dumps(dict(cpu_s=cpu, wall_s=wall, values=out)))
"#;

#[path = "../../../examples/common/cpu.rs"]
mod cpu;
use cpu::cpu_seconds;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let pairs: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(10_000);
    let python = args.get(2).cloned().unwrap_or_else(|| "python3".to_string());
    let config = SimConfig::default();
    let seqs = pairs.div_ceil(config.length - 1) as u32;
    let ids: Vec<u32> = (0..seqs).collect();
    let frames = simulate_many(&config, 5, &ids);
    let list: Vec<(&[u8], &[u8])> = frames
        .iter()
        .flat_map(|s| s.windows(2).map(|w| (w[0].image.as_slice(), w[1].image.as_slice())))
        .take(pairs)
        .collect();
    let mut ours = serde_json::Map::new();
    let mut values = Vec::new();
    for threads in [1usize, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let (c0, t0) = (cpu_seconds(), Instant::now());
        values = pool.install(|| {
            list.par_iter()
                .map_init(Ssim::default, |s, (a, b)| (s.ssim(a, b, 64, 64, 3).unwrap(), psnr(a, b)))
                .collect::<Vec<_>>()
        });
        let (cpu, wall) = (cpu_seconds() - c0, t0.elapsed().as_secs_f64());
        ours.insert(
            format!("threads_{threads}"),
            serde_json::json!({ "cpu_s": cpu, "wall_s": wall }),
        );
    }
    let path = std::env::temp_dir().join(format!("bench_ssim_{}.raw", std::process::id()));
    {
        let mut f = std::fs::File::create(&path).unwrap();
        for (a, b) in &list {
            f.write_all(a).unwrap();
            f.write_all(b).unwrap();
        }
    }
    let peer = Command::new(&python)
        .args(["-c", PYTHON, path.to_str().unwrap(), &list.len().to_string()])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| serde_json::from_slice::<serde_json::Value>(&o.stdout).ok());
    let _ = std::fs::remove_file(&path);
    let (mut max_ssim, mut max_psnr) = (0.0f64, 0.0f64);
    let mut peer_times = serde_json::Value::Null;
    if let Some(p) = &peer {
        for (v, w) in values.iter().zip(p["values"].as_array().unwrap()) {
            max_ssim = max_ssim.max((v.0 - w[0].as_f64().unwrap()).abs());
            max_psnr = max_psnr.max((v.1 - w[1].as_f64().unwrap()).abs());
        }
        peer_times = serde_json::json!({ "cpu_s": p["cpu_s"], "wall_s": p["wall_s"] });
    }
    let ours_cpu = ours["threads_1"]["cpu_s"].as_f64().unwrap();
    let peer_cpu = peer.as_ref().and_then(|p| p["cpu_s"].as_f64()).unwrap_or(f64::NAN);
    println!(
        "{}",
        serde_json::json!({
            "bench": "ssim+psnr",
            "pairs": list.len(),
            "image": "64x64x3",
            "ours": ours,
            "scikit_image": peer_times,
            "ratio_per_core": peer_cpu / ours_cpu,
            "max_abs_diff_ssim": max_ssim,
            "max_abs_diff_psnr": max_psnr,
        })
    );
}
