//! Train a tiny model for two iterations and write its checkpoint to the path given, for
//! `tools/check_checkpoint.py` (Python's safetensors) to open:
//!
//! ```text
//! cargo run -p gan --example write_checkpoint -- /tmp/tiny.safetensors
//! python3 stages/gan/tools/check_checkpoint.py /tmp/tiny.safetensors
//! ```

use gan::{Architecture, Dataset, TrainConfig, Trainer};

fn main() {
    let path = std::env::args().nth(1).unwrap_or_else(|| "tiny.safetensors".into());
    let arch = Architecture {
        resolution: 16,
        z_dim: 8,
        g_widths: vec![8, 4],
        d_widths: vec![4, 8],
        mbd_kernels: 6,
        mbd_kernel_dim: 3,
        d_first_batch_norm: false,
    };
    let config = TrainConfig { batch_size: 4, ..TrainConfig::default() };
    let data =
        Dataset::from_densities(16, (0..4 * 4096).map(|i| (i % 7 == 0) as u8 as f32).collect())
            .expect("data");
    let mut t = Trainer::new(arch, 1, &config, gan::Device::Cpu).expect("model");
    for _ in 0..2 {
        t.train_step(&data, &config).expect("step");
    }
    let bytes = t.checkpoint().and_then(|c| c.to_bytes()).expect("checkpoint");
    std::fs::write(&path, bytes).unwrap_or_else(|e| panic!("{path}: {e}"));
    println!("{path}");
}
