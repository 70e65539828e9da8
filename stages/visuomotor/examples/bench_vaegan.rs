//! One VAE-GAN training iteration (`VaeGan::train_step`: the D step on both heads, then the E/G
//! step with KL, masked MSE, the cycle term, the adversarial terms and feature matching) of the
//! `sagan` variant at width 1 and 64×64 (the spec's network, latent 64), timed; the PyTorch peer
//! of the same network and iteration is `tools/torch_vaegan.py`, and `tools/bench_vaegan.py`
//! runs both side by side at the same thread counts (`specs/visuomotor.md`: "≤ 1.0×").
//! Prints one JSON object.
//!
//! ```text
//! RAYON_NUM_THREADS=2 cargo run --example bench_vaegan -- [BATCH] [ITERS] [GAN] [WIDTH]
//! ```
//!
//! Defaults: batch 16 (`train_vaegan`'s default), 5 timed iterations after 2 warm-up ones,
//! `sagan`, width 1. The batch is fixed and pseudo-random: frames in [−1, 1), the masked frame
//! the frame with its left half at −1, classes cycling over the six objects and five colours
//! (the cost of a step does not depend on the values). Reported: wall seconds per iteration
//! (each, median, mean), CPU seconds per iteration (/proc/self/stat), the losses of the warm-up
//! steps (which changes to the kernels must keep to float rounding; later steps drift further,
//! Adam turning rounding-level gradients into full-size steps) and of the last, the thread counts of
//! rayon and of candle's GEMM, and the parameter counts of E + G and of D (the peer must have
//! the same).
//!
//! The allocator is the `pipeline` binary's, which runs the stage: mimalloc with purging
//! disabled (`MIMALLOC_PURGE_DELAY=-1`, set by re-executing itself unless it is set already).
//! candle allocates a fresh buffer per op; the system allocator hands the large ones back to
//! the kernel on free, so every such buffer comes back as page faults (about a fifth of an
//! iteration here).

use std::time::Instant;

use candle_core::{Device, Tensor};
use visuomotor::model::vaegan::{Batch, Gan, Losses, VaeGan, VaeGanConfig};

const WARMUP: usize = 2;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[path = "../../../examples/common/cpu.rs"]
mod cpu;
use cpu::cpu_seconds;

/// Deterministic pseudo-random f32 values in [−1, 1) (splitmix-style hash of the index).
fn values(n: usize, salt: u64) -> Vec<f32> {
    (0..n as u64)
        .map(|i| {
            let x = (i + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt.wrapping_mul(0xD1B5);
            let x = (x ^ (x >> 31)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            (((x >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0) as f32
        })
        .collect()
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let m = s.len() / 2;
    if s.len() % 2 == 1 {
        s[m]
    } else {
        (s[m - 1] + s[m]) / 2.0
    }
}

fn gan(name: &str) -> Gan {
    [Gan::Acgan, Gan::Sngan, Gan::Sagan, Gan::WganGp, Gan::Dragan, Gan::Cramer, Gan::Fisher]
        .into_iter()
        .find(|g| g.name() == name)
        .unwrap_or_else(|| panic!("gan {name:?}: want one of acgan, sngan, sagan, …"))
}

fn batch(c: &VaeGanConfig, n: usize, device: &Device) -> candle_core::Result<Batch> {
    let s = c.resolution;
    let frames = values(n * 3 * s * s, 1);
    let masked: Vec<f32> =
        frames.iter().enumerate().map(|(i, &v)| if i % s < s / 2 { -1.0 } else { v }).collect();
    let objects: Vec<u32> = (0..n as u32).map(|i| i % c.objects as u32).collect();
    let colours: Vec<u32> = (0..n as u32).map(|i| (i * 2) % c.colours as u32).collect();
    let mut one_hots = vec![0f32; n * c.classes()];
    for i in 0..n {
        one_hots[i * c.classes() + objects[i] as usize] = 1.0;
        one_hots[i * c.classes() + c.objects + colours[i] as usize] = 1.0;
    }
    Ok(Batch {
        frames: Tensor::from_vec(frames, (n, 3, s, s), device)?,
        masked: Tensor::from_vec(masked, (n, 3, s, s), device)?,
        one_hots: Tensor::from_vec(one_hots, (n, c.classes()), device)?,
        objects: Tensor::new(objects, device)?,
        colours: Tensor::new(colours, device)?,
    })
}

#[path = "../../../examples/common/alloc.rs"]
mod alloc;

fn main() {
    alloc::reexec_without_purging();
    // A pool of RAYON_NUM_THREADS threads (rayon's default count without it) that the whole
    // iteration runs in, as a stage runs on the engine's pool: the kernels' parallel loops then
    // start from a worker thread instead of handing every op over from the main thread.
    let threads = rayon::current_num_threads();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
    let out = pool.install(run);
    println!("{out}");
}

fn run() -> serde_json::Value {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, d: &str| args.get(i).cloned().unwrap_or_else(|| d.into());
    let n: usize = arg(0, "16").parse().expect("batch");
    let iters: usize = arg(1, "5").parse().expect("iterations");
    let variant = gan(&arg(2, "sagan"));
    let width: f64 = arg(3, "1").parse().expect("width");
    let device = Device::Cpu;
    let config = VaeGanConfig::spec(variant, width);
    let mut model = VaeGan::new(config, 1, &device).expect("the spec's VAE-GAN");
    let b = batch(&config, n, &device).expect("batch");
    let count = |vars: &[(String, candle_core::Var)]| -> usize {
        vars.iter().map(|(_, v)| v.as_tensor().elem_count()).sum()
    };
    let eg_params = count(&model.opt_eg.vars);
    let d_params = count(&model.opt_d.vars);
    let warmup: Vec<Losses> =
        (0..WARMUP).map(|_| model.train_step(&b).expect("warm-up iteration")).collect();
    let mut wall = Vec::with_capacity(iters);
    let cpu0 = cpu_seconds();
    let mut losses = None;
    for _ in 0..iters {
        let t0 = Instant::now();
        losses = Some(model.train_step(&b).expect("iteration"));
        wall.push(t0.elapsed().as_secs_f64());
    }
    let cpu = (cpu_seconds() - cpu0) / iters as f64;
    let losses = losses.unwrap_or_default();
    let json = |l: Losses| {
        serde_json::json!({
            "d": l.d, "kl": l.kl, "reconstruction": l.reconstruction,
            "cycle": l.cycle, "adv": l.adv, "feature_matching": l.feature_matching,
        })
    };
    serde_json::json!({
            "bench": "vaegan_step",
            "impl": "candle (visuomotor::model::vaegan)",
            "gan": variant.name(),
            "width": width,
            "resolution": config.resolution,
            "latent": config.latent,
            "batch": n,
            "threads": rayon::current_num_threads(),
            "candle_threads": candle_core::utils::get_num_threads(),
            "iterations": iters,
            "warmup": WARMUP,
            "wall_s": wall,
            "median_s": median(&wall),
            "mean_s": wall.iter().sum::<f64>() / iters as f64,
            "cpu_s_per_iteration": cpu,
            "eg_params": eg_params,
            "d_params": d_params,
            "warmup_losses": warmup.into_iter().map(json).collect::<Vec<_>>(),
            "last_losses": json(losses),
    })
}
