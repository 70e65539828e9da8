//! Benchmark of conv3d / conv_transpose3d forward + backward at the 3D-DCGAN's layer sizes.
//!
//! `cargo run --release -p conv3d --example bench_conv -- [--threads N] [--reps R] [--layers all|paper]`
//! prints one JSON object per layer on stdout (median seconds over the repetitions).
//! `examples/bench_conv_torch.py` measures the same in PyTorch.

use candle_core::{DType, Device, Tensor, Var};
use conv3d::{conv3d, conv_transpose3d, Conv3dParams, ConvTranspose3dParams};
use std::time::Instant;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// One benchmarked layer: a conv (`transpose == false`) or a transposed conv.
struct Layer {
    name: &'static str,
    transpose: bool,
    batch: usize,
    cin: usize,
    cout: usize,
    size: usize,
}

const LAYERS: &[Layer] = &[
    Layer { name: "conv3d_64_128_16", transpose: false, batch: 64, cin: 64, cout: 128, size: 16 },
    Layer { name: "convT_128_64_8", transpose: true, batch: 64, cin: 128, cout: 64, size: 8 },
    Layer { name: "conv3d_1_64_32", transpose: false, batch: 64, cin: 1, cout: 64, size: 32 },
    Layer { name: "conv3d_128_256_8", transpose: false, batch: 64, cin: 128, cout: 256, size: 8 },
    Layer { name: "convT_256_128_4", transpose: true, batch: 64, cin: 256, cout: 128, size: 4 },
    Layer { name: "convT_64_1_16", transpose: true, batch: 64, cin: 64, cout: 1, size: 16 },
];

fn seeded(dims: &[usize], seed: u64) -> candle_core::Result<Tensor> {
    // A cheap deterministic pattern; the values do not matter for timing.
    let len: usize = dims.iter().product();
    let data: Vec<f32> = (0..len)
        .map(|i| {
            let h = (i as u64 ^ seed).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            ((h >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        })
        .collect();
    Tensor::from_vec(data, dims, &Device::Cpu)
}

/// CPU time of the whole process (all threads) in seconds, from `/proc/self/stat` (Linux;
/// clock ticks of 10 ms). On a loaded machine CPU-seconds compare better than wall time.
fn process_cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // After the parenthesized command name come state, ppid, … ; utime and stime are the
    // 12th and 13th of those (fields 14 and 15 of proc(5)).
    let rest = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
    (tick(11) + tick(12)) / 100.0
}

/// Median forward wall time, forward+backward wall time and forward+backward CPU time.
fn time_layer(l: &Layer, reps: usize) -> candle_core::Result<(f64, f64, f64)> {
    let k = 4;
    let x = Var::from_tensor(&seeded(&[l.batch, l.cin, l.size, l.size, l.size], 1)?)?;
    let wdims = if l.transpose { [l.cin, l.cout, k, k, k] } else { [l.cout, l.cin, k, k, k] };
    let w = Var::from_tensor(&(seeded(&wdims, 2)? * 0.02)?)?;
    let out_size = if l.transpose { l.size * 2 } else { l.size / 2 };
    let g = seeded(&[l.batch, l.cout, out_size, out_size, out_size], 3)?;
    let mut fwd = Vec::new();
    let mut total = Vec::new();
    let mut cpu = Vec::new();
    for _ in 0..reps + 1 {
        let c0 = process_cpu_s();
        let t0 = Instant::now();
        let y = if l.transpose {
            let p = ConvTranspose3dParams { stride: 2, padding: 1, output_padding: 0 };
            conv_transpose3d(x.as_tensor(), w.as_tensor(), p)?
        } else {
            conv3d(x.as_tensor(), w.as_tensor(), Conv3dParams { stride: 2, padding: 1 })?
        };
        let t1 = Instant::now();
        let grads = y.mul(&g)?.sum_all()?.backward()?;
        let t2 = Instant::now();
        cpu.push(process_cpu_s() - c0);
        assert!(grads.get(x.as_tensor()).is_some() && grads.get(w.as_tensor()).is_some());
        fwd.push((t1 - t0).as_secs_f64());
        total.push((t2 - t0).as_secs_f64());
    }
    // Drop the warm-up run, take medians.
    let median = |v: &mut Vec<f64>| {
        v.remove(0);
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    Ok((median(&mut fwd), median(&mut total), median(&mut cpu)))
}

#[path = "../../../examples/common/alloc.rs"]
mod alloc;

fn main() -> candle_core::Result<()> {
    // mimalloc with purging disabled, as the `pipeline` binary runs (freed buffers stay
    // committed instead of coming back as page faults): set by re-executing itself.
    alloc::reexec_without_purging();
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1));
    let threads: usize = arg("--threads").and_then(|s| s.parse().ok()).unwrap_or(2);
    let reps: usize = arg("--reps").and_then(|s| s.parse().ok()).unwrap_or(3);
    let paper_only = arg("--layers").map(|s| s == "paper").unwrap_or(false);
    // candle's own elementwise ops read RAYON_NUM_THREADS; our kernels use the global pool.
    std::env::set_var("RAYON_NUM_THREADS", threads.to_string());
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .map_err(candle_core::Error::wrap)?;
    let _ = DType::F32;
    for l in LAYERS.iter().take(if paper_only { 2 } else { LAYERS.len() }) {
        let (fwd, total, cpu) = time_layer(l, reps)?;
        println!(
            "{}",
            serde_json::json!({
                "impl": "conv3d-rs", "layer": l.name, "threads": threads, "batch": l.batch,
                "forward_s": fwd, "forward_backward_s": total, "forward_backward_cpu_s": cpu,
            })
        );
    }
    Ok(())
}
