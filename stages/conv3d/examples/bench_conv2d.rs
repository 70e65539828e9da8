//! The 2-D layers of the single-frame DNA GAN (`specs/video.md`) forward + backward, through
//! candle's own `conv2d` / `conv_transpose2d` and through this crate's `conv2d` /
//! `conv_transpose2d` (the 3-D kernels with a depth-1 axis), side by side in one run:
//! `cargo run --release -p conv3d --example bench_conv2d -- [--threads N] [--reps R] [--batch B]`.
//!
//! Prints one JSON object per layer and implementation (median seconds over the repetitions)
//! and one with the ratios. The results of both are compared (max relative difference).

use candle_core::{Device, Tensor, Var};
use conv3d::{conv2d, conv_transpose2d, Conv2dConfig, ConvTranspose2dConfig};
use std::time::Instant;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// A layer's forward map.
type Map = Box<dyn Fn(&Tensor, &Tensor) -> candle_core::Result<Tensor>>;

struct Layer {
    name: &'static str,
    transpose: bool,
    cin: usize,
    cout: usize,
    /// Input side.
    size: usize,
}

/// 5×5 kernels, stride 2, padding 2 (transposed: output padding 1, doubling the side).
const LAYERS: &[Layer] = &[
    Layer { name: "G conv1 3->32 64->32", transpose: false, cin: 3, cout: 32, size: 64 },
    Layer { name: "G conv2 32->64 32->16", transpose: false, cin: 32, cout: 64, size: 32 },
    Layer { name: "G deconv 128->128 16->32", transpose: true, cin: 128, cout: 128, size: 16 },
    Layer { name: "G deconv 128->25 32->64", transpose: true, cin: 128, cout: 25, size: 32 },
    Layer { name: "D conv1 6->64 64->32", transpose: false, cin: 6, cout: 64, size: 64 },
];

fn seeded(dims: &[usize], seed: u64) -> candle_core::Result<Tensor> {
    let len: usize = dims.iter().product();
    let data: Vec<f32> = (0..len)
        .map(|i| {
            let h = (i as u64 ^ seed).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            ((h >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        })
        .collect();
    Tensor::from_vec(data, dims, &Device::Cpu)
}

/// Forward and forward+backward medians of one implementation, and its output and gradients.
fn time(
    f: &dyn Fn(&Tensor, &Tensor) -> candle_core::Result<Tensor>,
    x: &Var,
    w: &Var,
    g: &Tensor,
    reps: usize,
) -> candle_core::Result<(f64, f64, Vec<Vec<f32>>)> {
    let (mut fwd, mut total) = (Vec::new(), Vec::new());
    let mut values = Vec::new();
    for _ in 0..reps + 1 {
        let t0 = Instant::now();
        let y = f(x.as_tensor(), w.as_tensor())?;
        let t1 = Instant::now();
        let grads = y.mul(g)?.sum_all()?.backward()?;
        let t2 = Instant::now();
        fwd.push((t1 - t0).as_secs_f64());
        total.push((t2 - t0).as_secs_f64());
        let flat = |t: &Tensor| t.flatten_all().and_then(|t| t.to_vec1::<f32>());
        values = vec![
            flat(&y)?,
            flat(grads.get(x.as_tensor()).expect("dx"))?,
            flat(grads.get(w.as_tensor()).expect("dw"))?,
        ];
    }
    let median = |v: &mut Vec<f64>| {
        v.remove(0);
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    Ok((median(&mut fwd), median(&mut total), values))
}

fn rel_diff(a: &[Vec<f32>], b: &[Vec<f32>]) -> f64 {
    let mut worst = 0.0f64;
    for (x, y) in a.iter().zip(b) {
        let scale = y.iter().fold(1e-12f64, |m, v| m.max(v.abs() as f64));
        let d = x.iter().zip(y).fold(0.0f64, |m, (p, q)| m.max((p - q).abs() as f64));
        worst = worst.max(d / scale);
    }
    worst
}

fn main() -> candle_core::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1));
    let threads: usize = arg("--threads").and_then(|s| s.parse().ok()).unwrap_or(2);
    let reps: usize = arg("--reps").and_then(|s| s.parse().ok()).unwrap_or(3);
    let batch: usize = arg("--batch").and_then(|s| s.parse().ok()).unwrap_or(16);
    // candle's CPU kernels read RAYON_NUM_THREADS; ours use the global pool.
    std::env::set_var("RAYON_NUM_THREADS", threads.to_string());
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .map_err(candle_core::Error::wrap)?;
    for l in LAYERS {
        let x = Var::from_tensor(&seeded(&[batch, l.cin, l.size, l.size], 1)?)?;
        let out = if l.transpose { 2 * l.size } else { l.size / 2 };
        let g = seeded(&[batch, l.cout, out, out], 3)?;
        let (candle, ours): (Map, Map) = if l.transpose {
            let c = ConvTranspose2dConfig {
                stride: [2; 2],
                padding: [2; 2],
                output_padding: [1; 2],
                dilation: [1; 2],
            };
            (
                Box::new(|x: &Tensor, w: &Tensor| x.conv_transpose2d(w, 2, 1, 2, 1)),
                Box::new(move |x: &Tensor, w: &Tensor| conv_transpose2d(x, w, &c)),
            )
        } else {
            let c = Conv2dConfig { stride: [2; 2], padding: [2; 2], dilation: [1; 2] };
            (
                Box::new(|x: &Tensor, w: &Tensor| x.conv2d(w, 2, 2, 1, 1)),
                Box::new(move |x: &Tensor, w: &Tensor| conv2d(x, w, &c)),
            )
        };
        let wdims = if l.transpose { [l.cin, l.cout, 5, 5] } else { [l.cout, l.cin, 5, 5] };
        let w = Var::from_tensor(&(seeded(&wdims, 2)? * 0.05)?)?;
        let (cf, ct, cv) = time(&*candle, &x, &w, &g, reps)?;
        let (of, ot, ov) = time(&*ours, &x, &w, &g, reps)?;
        println!(
            "{}",
            serde_json::json!({
                "layer": l.name, "batch": batch, "threads": threads,
                "candle_forward_s": cf, "candle_forward_backward_s": ct,
                "conv3d_forward_s": of, "conv3d_forward_backward_s": ot,
                "speedup_forward": cf / of, "speedup_forward_backward": ct / ot,
                "max_rel_diff": rel_diff(&ov, &cv),
            })
        );
    }
    Ok(())
}
