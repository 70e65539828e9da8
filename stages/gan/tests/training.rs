//! Acceptance 2 and 3 on a tiny prior (16³ cylinders, small widths): the losses move as a GAN's
//! should, resuming is exact, the thread count changes nothing. The finetune's loop is tested in
//! `finetune.rs`; whether its weights move the quality against the constant-weight control is
//! the study's question, not a unit test's (at this size they do not, reliably: see pg.md).

use gan::{Architecture, Checkpoint, Dataset, Objective, TrainConfig, Trainer};
use rand::Rng;

const RES: usize = 16;

fn tiny() -> Architecture {
    Architecture {
        resolution: RES,
        z_dim: 16,
        g_widths: vec![16, 8],
        d_widths: vec![8, 16],
        mbd_kernels: 8,
        mbd_kernel_dim: 3,
        d_first_batch_norm: true,
    }
}

fn config() -> TrainConfig {
    TrainConfig { batch_size: 8, lr_g: 2.5e-3, lr_d: 1e-3, ..TrainConfig::default() }
}

/// Solid cylinders along a random grid axis, random radius, length and center.
fn cylinders(count: usize, seed: u64) -> (Dataset, f64) {
    let mut r = gan::rng::stream(seed, "cylinders", 0);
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
    let mean = values.iter().map(|&v| v as f64).sum::<f64>() / values.len() as f64;
    (Dataset::from_densities(RES, values).unwrap(), mean)
}

fn train(trainer: &mut Trainer, data: &Dataset, n: usize) -> Vec<gan::LogRow> {
    (0..n).map(|_| trainer.train_step(data, &config()).unwrap()).collect()
}

fn fresh(seed: u64) -> Trainer {
    Trainer::new(tiny(), seed, &config(), gan::Device::Cpu).unwrap()
}

fn bytes(t: &Trainer) -> Vec<u8> {
    t.checkpoint().unwrap().to_bytes().unwrap()
}

#[test]
fn a_short_run_learns_the_prior() {
    let (data, data_mean) = cylinders(64, 1);
    let mut t = fresh(7);
    let before = t.sample(32, 16, 3).unwrap();
    let rows = train(&mut t, &data, 60);
    let after = t.sample(32, 16, 3).unwrap();
    let mean = |v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
    // Untrained, G's outputs sit near 0.5; trained, the mean density approaches the data's
    // (about 0.1 here).
    assert!((mean(&before) - 0.5).abs() < 0.1, "untrained mean {}", mean(&before));
    assert!(
        (mean(&after) - data_mean).abs() < 0.5 * (mean(&before) - data_mean).abs(),
        "mean {} vs data {data_mean}",
        mean(&after)
    );
    // The discriminator separates real from fake at first, and then the generator catches up.
    let gap =
        |r: &[gan::LogRow]| r.iter().map(|r| r.d_real - r.d_fake).sum::<f64>() / r.len() as f64;
    assert!(gap(&rows[..20]) > 0.0, "D never separated real from fake");
    assert!(rows.iter().all(|r| r.loss_d.is_finite() && r.loss_g.is_finite()));
    let first_g = rows[..10].iter().map(|r| r.loss_g).sum::<f64>();
    let spread = rows.iter().map(|r| (r.loss_g * 10.0 - first_g).abs()).fold(0.0, f64::max);
    assert!(spread > 0.1, "the generator loss never moved");
}

#[test]
fn resuming_equals_training_straight() {
    let (data, _) = cylinders(20, 2);
    let mut straight = fresh(11);
    train(&mut straight, &data, 6);
    let mut first = fresh(11);
    train(&mut first, &data, 3);
    let ck = Checkpoint::from_bytes(&bytes(&first)).unwrap();
    let mut resumed = Trainer::from_checkpoint(&ck, 11, &config(), gan::Device::Cpu).unwrap();
    assert_eq!(resumed.iteration, 3);
    train(&mut resumed, &data, 3);
    assert_eq!(bytes(&resumed), bytes(&straight));
}

#[test]
fn thread_count_changes_nothing() {
    let (data, _) = cylinders(20, 3);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut t = fresh(5);
            train(&mut t, &data, 3);
            (bytes(&t), t.sample(10, 4, 9).unwrap())
        })
    };
    let one = run(1);
    let two = run(2);
    assert!(one == two, "1 and 2 threads differ");
}

#[test]
fn batch_larger_than_the_dataset_samples_with_replacement() {
    let (data, _) = cylinders(3, 4);
    let mut t = fresh(1);
    let row = t.train_step(&data, &config()).unwrap();
    assert!(row.loss_d.is_finite());
}

#[test]
fn wrong_resolution_is_refused() {
    let values = vec![0.0f32; 2 * 8 * 8 * 8];
    let data = Dataset::from_densities(8, values).unwrap();
    let err = fresh(1).train_step(&data, &config()).unwrap_err().to_string();
    assert!(err.contains("8³") && err.contains("16³"), "{err}");
}

#[test]
fn weights_follow_the_spec() {
    let w = gan::pg::paper_weights(&[1.0, 2.0, 3.0], Objective::Minimize);
    // z = (−1.22, 0, 1.22): 1 − z = (2.22, 1, −0.22) clipped to [0, 2].
    assert_eq!(w, vec![2.0, 1.0, 0.0]);
    let w = gan::pg::paper_weights(&[1.0, 2.0, 4.0], Objective::Maximize);
    let (mean, std) = (
        7.0 / 3.0,
        ((4.0 / 3.0f64).powi(2) + (1.0 / 3.0f64).powi(2) + (5.0 / 3.0f64).powi(2)) / 3.0,
    );
    let z: Vec<f64> = [1.0, 2.0, 4.0].iter().map(|q| (q - mean) / std.sqrt()).collect();
    assert!(
        (w[1] - (1.0 + z[1])).abs() < 1e-12
            && w[0] == 0.0
            && (w[2] - (1.0 + z[2]).min(2.0)).abs() < 1e-12,
        "{w:?}"
    );
    assert_eq!(gan::pg::paper_weights(&[4.0, 4.0], Objective::Minimize), vec![1.0, 1.0]);
}

#[test]
fn checkpoint_holds_the_documented_tensors() {
    let (data, _) = cylinders(8, 6);
    let mut t = fresh(2);
    train(&mut t, &data, 1);
    let bytes = bytes(&t);
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut want: Vec<(String, Vec<usize>)> = tiny().tensor_shapes();
    let learned: Vec<(String, Vec<usize>)> = want
        .iter()
        .filter(|(n, _)| !n.ends_with("running_mean") && !n.ends_with("running_var"))
        .cloned()
        .collect();
    for (n, s) in learned {
        want.push((format!("adam.m.{n}"), s.clone()));
        want.push((format!("adam.v.{n}"), s));
    }
    want.sort();
    let mut got: Vec<(String, Vec<usize>)> =
        st.tensors().into_iter().map(|(n, v)| (n, v.shape().to_vec())).collect();
    got.sort();
    assert_eq!(got, want);
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().clone().unwrap();
    assert_eq!(meta["iteration"], "1");
    assert_eq!(meta["format"], gan::checkpoint::FORMAT);
    let arch: Architecture = serde_json::from_str(&meta["architecture"]).unwrap();
    assert_eq!(arch, tiny());
}

#[test]
fn non_finite_losses_stop_with_the_iteration() {
    let (data, _) = cylinders(8, 7);
    let mut t = fresh(2);
    train(&mut t, &data, 2);
    let (_, w) = &t.generator.vars[0];
    w.set(&(w.as_tensor() * f64::NAN).unwrap()).unwrap();
    let err = t.train_step(&data, &config()).unwrap_err();
    assert!(matches!(err, gan::GanError::NonFinite { iteration: 3, .. }), "{err}");
    assert!(err.to_string().contains("iteration 3"), "{err}");
}
