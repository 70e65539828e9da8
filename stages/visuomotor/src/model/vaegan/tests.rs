use super::nets::realness;
use super::*;

use crate::testing::normal as values;

/// A batch of `n` frames at side `s`: smooth waves in [−1, 1] with per-frame random phases
/// and directions, the masked frame the frame with its left half blacked out (−1), classes
/// cycling.
fn batch(c: &VaeGanConfig, n: usize, seed: u64) -> Batch {
    let s = c.resolution;
    let r = values(&[n, 3], seed).to_vec2::<f32>().unwrap();
    let frames: Vec<f32> = (0..n * 3 * s * s)
        .map(|i| {
            let (k, ch, y, x) = (i / (3 * s * s), (i / (s * s)) % 3, (i / s) % s, i % s);
            let (u, v) = (x as f32 / s as f32, y as f32 / s as f32);
            (3.0 * r[k][0] * u + 3.0 * r[k][1] * v + r[k][2] + ch as f32).sin() * 0.9
        })
        .collect();
    let frames = Tensor::from_vec(frames, (n, 3, s, s), &Device::Cpu).unwrap();
    let mask: Vec<f32> =
        (0..n * 3 * s * s).map(|i| if i % s < s / 2 { 0.0 } else { 1.0 }).collect();
    let mask = Tensor::from_vec(mask, (n, 3, s, s), &Device::Cpu).unwrap();
    let masked = ((&frames * &mask).unwrap() + (mask.affine(1.0, -1.0).unwrap())).unwrap();
    let objects: Vec<u32> = (0..n as u32).map(|i| i % c.objects as u32).collect();
    let colours: Vec<u32> = (0..n as u32).map(|i| (i * 2) % c.colours as u32).collect();
    let mut oh = vec![0f32; n * c.classes()];
    for i in 0..n {
        oh[i * c.classes() + objects[i] as usize] = 1.0;
        oh[i * c.classes() + c.objects + colours[i] as usize] = 1.0;
    }
    Batch {
        frames,
        masked,
        one_hots: Tensor::from_vec(oh, (n, c.classes()), &Device::Cpu).unwrap(),
        objects: Tensor::new(objects, &Device::Cpu).unwrap(),
        colours: Tensor::new(colours, &Device::Cpu).unwrap(),
    }
}

fn tiny(gan: Gan) -> VaeGanConfig {
    VaeGanConfig { resolution: 32, ..VaeGanConfig::spec(gan, 0.25) }
}

#[test]
fn the_spec_networks_have_the_documented_shapes() {
    let c = VaeGanConfig::spec(Gan::Sagan, 1.0);
    let mut m = VaeGan::new(c, 1, &Device::Cpu).unwrap();
    let b = batch(&c, 2, 1);
    let (z, mu, log_sigma) = m.encode(&b, Pass::EVAL).unwrap();
    assert_eq!((z.dims(), mu.dims()), (&[2, 64][..], &[2, 64][..]));
    let bound = log_sigma.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
    assert!(bound <= nets::LOG_SIGMA_BOUND as f32);
    let out = m.generator.forward(&z, &b.one_hots, Pass::EVAL).unwrap();
    assert_eq!(out.dims(), [2, 6, 64, 64]);
    assert!(out.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap() <= 1.0);
    let j = m.discriminator.forward(&b.frames, 1, Pass::EVAL).unwrap();
    assert_eq!((j.objects.dims(), j.colours.dims()), (&[2, 7][..], &[2, 6][..]));
    assert_eq!(j.features.dims(), [2, 64, 8, 8]);
    assert!(m.generator.attention.is_some() && m.discriminator.attention.is_some());
}

#[test]
fn a_frozen_discriminator_judges_alike_and_takes_no_gradient() {
    let c = tiny(Gan::Sagan);
    let mut m = VaeGan::new(c, 1, &Device::Cpu).unwrap();
    let x = Var::from_tensor(&batch(&c, 3, 2).frames).unwrap();
    let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    // Evaluation mode, so that both passes see the same power-iteration state.
    let frozen = Pass { frozen: true, ..Pass::EVAL };
    let j = m.discriminator.forward(x.as_tensor(), 1, frozen).unwrap();
    let k = m.discriminator.forward(x.as_tensor(), 1, Pass::EVAL).unwrap();
    assert_eq!(flat(&j.objects), flat(&k.objects));
    assert_eq!(flat(&j.features), flat(&k.features));
    let loss = (j.objects.sum_all().unwrap() + j.colours.sum_all().unwrap()).unwrap();
    let grads = loss.backward().unwrap();
    assert!(grads.get(x.as_tensor()).is_some());
    for (name, v) in &m.opt_d.vars {
        assert!(grads.get(v.as_tensor()).is_none(), "{name} took a gradient");
    }
    let unfrozen = (k.objects.sum_all().unwrap() + k.colours.sum_all().unwrap()).unwrap();
    let g2 = unfrozen.backward().unwrap();
    // Unfrozen, every variable of the trunk and of this head takes one.
    let judged = m.opt_d.vars.iter().filter(|(name, _)| !name.contains(".masked."));
    assert!(judged.clone().count() > 0);
    for (name, v) in judged {
        assert!(g2.get(v.as_tensor()).is_some(), "{name} took no gradient");
    }
    let (a, b) = (flat(grads.get(x.as_tensor()).unwrap()), flat(g2.get(x.as_tensor()).unwrap()));
    assert_eq!(a, b);
}

#[test]
fn each_variant_has_its_parts_and_bad_sizes_are_refused() {
    let dev = Device::Cpu;
    let count = |g| VaeGan::new(tiny(g), 1, &dev).unwrap().vars().len();
    // sagan = acgan + two attention blocks of 7 variables each; sngan adds no variables.
    assert_eq!(count(Gan::Sagan), count(Gan::Acgan) + 14);
    assert_eq!(count(Gan::Sngan), count(Gan::Acgan));
    for g in [Gan::WganGp, Gan::Dragan, Gan::Cramer, Gan::Fisher] {
        assert_eq!(count(g), count(Gan::Acgan), "{g:?}");
    }
    let narrow = VaeGanConfig::spec(Gan::Sagan, 0.125).check().unwrap_err();
    assert!(narrow.contains("width ≥ 0.25"), "{narrow}");
    assert!(VaeGanConfig { resolution: 40, ..tiny(Gan::Acgan) }.check().is_err());
}

#[test]
fn kl_realness_and_feature_matching_match_their_formulas() {
    let mu = Tensor::new(&[[0.5f32, -1.0], [0.0, 2.0]], &Device::Cpu).unwrap();
    let ls = Tensor::new(&[[0.1f32, -0.3], [0.0, 0.7]], &Device::Cpu).unwrap();
    let kl = kl_divergence(&mu, &ls).unwrap().to_scalar::<f32>().unwrap();
    let direct: f32 = [(0.5f32, 0.1f32), (-1.0, -0.3), (0.0, 0.0), (2.0, 0.7)]
        .iter()
        .map(|&(m, l)| 0.5 * (m * m + (2.0 * l).exp() - 1.0) - l)
        .sum::<f32>()
        / 4.0;
    assert!((kl - direct).abs() < 1e-6);
    let logits = Tensor::new(&[[1.0f32, 0.0, 2.0, -1.0]], &Device::Cpu).unwrap();
    let s = realness(&logits).unwrap().to_vec1::<f32>().unwrap()[0];
    let want = (0f32.exp() + 2f32.exp() + (-1f32).exp()).ln() - 1.0;
    assert!((s - want).abs() < 1e-6);
    let (a, b) = (values(&[3, 2, 2, 2], 1), values(&[3, 2, 2, 2], 2));
    let fm = feature_matching(&a, &b).unwrap().to_scalar::<f32>().unwrap();
    let (av, bv) = (
        a.flatten_from(1).unwrap().to_vec2::<f32>().unwrap(),
        b.flatten_from(1).unwrap().to_vec2::<f32>().unwrap(),
    );
    let direct: f32 = (0..8)
        .map(|k| {
            let ma = av.iter().map(|r| r[k]).sum::<f32>() / 3.0;
            let mb = bv.iter().map(|r| r[k]).sum::<f32>() / 3.0;
            (ma - mb).powi(2)
        })
        .sum::<f32>()
        / 8.0;
    assert!((fm - direct).abs() < 1e-6);
}

#[test]
fn training_lowers_the_reconstruction_error_for_every_variant() {
    for gan in
        [Gan::Acgan, Gan::Sngan, Gan::Sagan, Gan::WganGp, Gan::Dragan, Gan::Cramer, Gan::Fisher]
    {
        let c = tiny(gan);
        let mut m = VaeGan::new(c, 3, &Device::Cpu).unwrap();
        // A faster rate than the spec's 1e-4, so that 40 steps show the descent.
        m.opt_eg.config.lr = 2e-3;
        m.opt_d.config.lr = 2e-3;
        let b = batch(&c, 4, 5);
        let first = m.train_step(&b).unwrap();
        let mut last = first;
        for _ in 0..40 {
            last = m.train_step(&b).unwrap();
        }
        for v in [last.d, last.kl, last.cycle, last.adv, last.feature_matching] {
            assert!(v.is_finite(), "{gan:?}: {last:?}");
        }
        assert!(
            last.reconstruction < 0.7 * first.reconstruction,
            "{gan:?}: reconstruction {} → {}",
            first.reconstruction,
            last.reconstruction
        );
    }
}

#[test]
fn a_step_is_a_function_of_the_seed_whatever_the_thread_count() {
    let run = |threads: usize, seed: u64| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let c = tiny(Gan::Sagan);
            let mut m = VaeGan::new(c, seed, &Device::Cpu).unwrap();
            let b = batch(&c, 3, 7);
            (0..3).map(|_| m.train_step(&b).unwrap()).collect::<Vec<_>>()
        })
    };
    let one = run(1, 4);
    assert_eq!(one, run(2, 4));
    assert_ne!(one, run(1, 5));
}

#[test]
fn resuming_from_a_checkpoint_gives_the_bytes_of_an_uninterrupted_run() {
    // Every variant's state: batch-norm statistics, spectral-norm vectors (sagan), the Fisher
    // multipliers (fisher), both optimizers' moments and step counts.
    for gan in [Gan::Sagan, Gan::Fisher] {
        let c = tiny(gan);
        let b = batch(&c, 3, 9);
        let mut straight = VaeGan::new(c, 6, &Device::Cpu).unwrap();
        for _ in 0..4 {
            straight.train_step(&b).unwrap();
        }
        let mut first = VaeGan::new(c, 6, &Device::Cpu).unwrap();
        for _ in 0..2 {
            first.train_step(&b).unwrap();
        }
        let saved = first.to_bytes().unwrap();
        let mut resumed = VaeGan::from_bytes(&saved, &Device::Cpu).unwrap();
        assert_eq!(resumed.to_bytes().unwrap(), saved);
        for _ in 0..2 {
            resumed.train_step(&b).unwrap();
        }
        assert_eq!(resumed.to_bytes().unwrap(), straight.to_bytes().unwrap(), "{gan:?}");
        if gan == Gan::Fisher {
            assert!(straight.fisher_lambda.iter().all(|l| *l != 0.0));
        }
    }
}

#[test]
fn a_checkpoint_of_another_configuration_is_refused_and_changes_nothing() {
    let b = batch(&tiny(Gan::Acgan), 2, 1);
    let mut a = VaeGan::new(tiny(Gan::Acgan), 1, &Device::Cpu).unwrap();
    a.train_step(&b).unwrap();
    let mut other = VaeGan::new(tiny(Gan::Sngan), 1, &Device::Cpu).unwrap();
    let before = other.to_bytes().unwrap();
    let e = other.restore(&a.to_bytes().unwrap()).unwrap_err().to_string();
    assert!(e.contains("differs"), "{e}");
    assert_eq!(other.to_bytes().unwrap(), before);
    assert!(VaeGan::from_bytes(b"not a checkpoint", &Device::Cpu).is_err());
}
