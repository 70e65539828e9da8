//! Train the tiny model of the tests (16³ cylinders, small widths) for a while and write
//! training objects and samples as raw f32 grids plus the log as CSV, for
//! `tools/slices.py` to turn into a PNG of projections:
//!
//! ```text
//! cargo run -p gan --example train_tiny -- OUT_DIR [iterations]
//! python3 stages/gan/tools/slices.py OUT_DIR
//! ```

use std::fmt::Write as _;

use gan::{Architecture, Dataset, TrainConfig, Trainer};
use rand::Rng;

const RES: usize = 16;

fn main() {
    let mut args = std::env::args().skip(1);
    let out = std::path::PathBuf::from(args.next().unwrap_or_else(|| "tiny-run".into()));
    let iterations: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(300);
    std::fs::create_dir_all(&out).expect("output folder");
    let mut r = gan::rng::stream(1, "cylinders", 0);
    let count = 256;
    let mut values = Vec::with_capacity(count * RES * RES * RES);
    for _ in 0..count {
        let axis = r.random_range(0..3usize);
        let radius = r.random_range(2.0..4.0f32);
        let half = r.random_range(3.0..6.0f32);
        let c =
            [r.random_range(6.0..9.0f32), r.random_range(6.0..9.0f32), r.random_range(6.0..9.0f32)];
        for z in 0..RES {
            for y in 0..RES {
                for x in 0..RES {
                    let p = [x as f32, y as f32, z as f32];
                    let along = (p[axis] - c[axis]).abs();
                    let radial: f32 =
                        (0..3).filter(|&k| k != axis).map(|k| (p[k] - c[k]).powi(2)).sum();
                    values.push(if along <= half && radial <= radius * radius { 1.0 } else { 0.0 });
                }
            }
        }
    }
    let real: Vec<f32> = values[..16 * RES * RES * RES].to_vec();
    let data = Dataset::from_densities(RES, values).expect("data");
    let arch = Architecture {
        resolution: RES,
        z_dim: 32,
        g_widths: vec![64, 32],
        d_widths: vec![32, 64],
        mbd_kernels: 16,
        mbd_kernel_dim: 4,
        d_first_batch_norm: false,
    };
    let config = TrainConfig { batch_size: 32, lr_g: 1e-3, lr_d: 2e-4, ..TrainConfig::default() };
    let mut t = Trainer::new(arch, 7, &config, gan::Device::Cpu).expect("model");
    let mut log = String::from("iteration,loss_d,loss_g,d_real,d_fake,d_updated\n");
    for _ in 0..iterations {
        let row = t.train_step(&data, &config).expect("step");
        let _ = writeln!(
            log,
            "{},{},{},{},{},{}",
            row.iteration, row.loss_d, row.loss_g, row.d_real, row.d_fake, row.d_updated
        );
    }
    let samples = t.sample(16, 16, 5).expect("samples");
    let bytes = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    std::fs::write(out.join("real.f32"), bytes(&real)).expect("write");
    std::fs::write(out.join("samples.f32"), bytes(&samples)).expect("write");
    std::fs::write(out.join("log.csv"), log).expect("write");
    println!("{}", out.display());
}
