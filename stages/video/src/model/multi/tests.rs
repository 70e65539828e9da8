use candle_core::{DType, Device, Tensor, Var};

use super::*;
use crate::model::STATE;

const N: usize = 2;
const KINDS: [ModelKind; 2] = [ModelKind::MultiCdna, ModelKind::MultiDna];

/// The models at width 1/8 with 4×4 transforms: the layer structure of the spec, small.
fn small(model: ModelKind) -> Architecture {
    Architecture { width: 0.125, dna_k: 4, cdna_k: 4, ..Architecture::spec(model) }
}

/// A deterministic pseudo-random f32 tensor in [−1, 1).
fn values(shape: &[usize], salt: u64) -> Tensor {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n as u64)
        .map(|i| {
            let x = (i + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt.wrapping_mul(0xD1B5_4A32);
            let x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
            ((x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) as f32
        })
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

fn clip(n: usize, salt: u64) -> Clip {
    Clip { frames: values(&[n, 6, 3, 64, 64], salt), state_actions: values(&[n, 6, SA], salt + 1) }
}

/// Clip `i` of a batch alone.
fn one(clip: &Clip, i: usize) -> Clip {
    Clip {
        frames: clip.frames.narrow(0, i, 1).unwrap(),
        state_actions: clip.state_actions.narrow(0, i, 1).unwrap(),
    }
}

fn flat(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_dtype(DType::F32).unwrap().to_vec1().unwrap()
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    flat(a).iter().zip(flat(b)).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn model(arch: &Architecture, seed: u64) -> Multi {
    Multi::new(arch, seed, &Device::Cpu).unwrap()
}

fn future(clip: &Clip) -> Tensor {
    clip.frames.narrow(1, CONTEXT, PREDICTED).unwrap()
}

#[test]
fn predictions_have_the_clip_shape_and_stay_in_range_and_logits_are_per_clip() {
    for kind in KINDS {
        let mut m = model(&small(kind), 1);
        let c = clip(N, 10);
        for mode in [Mode::Train, Mode::Eval] {
            let p = m.generate(&c, mode).unwrap();
            assert_eq!(p.frames.dims(), [N, PREDICTED, 3, 64, 64], "{kind:?}");
            assert!(p.states.is_none());
            let v = flat(&p.frames);
            assert!(v.iter().all(|x| x.abs() <= 1.0 + 1e-5), "{kind:?} leaves [−1, 1]");
            // The prediction is not the copy of frame₂ everywhere: the transforms do something.
            let last = c.frames.narrow(1, 1, 1).unwrap().broadcast_as(p.frames.shape()).unwrap();
            assert!(max_abs_diff(&p.frames, &last) > 1e-4, "{kind:?}");
            let logits = m.discriminate(&c, &p.frames, mode, false).unwrap();
            assert_eq!(logits.dims(), [N], "{kind:?}");
            assert!(flat(&logits).iter().all(|x| x.is_finite()));
        }
    }
}

#[test]
fn the_generator_reads_neither_the_future_frames_nor_other_state_actions() {
    for kind in KINDS {
        let mut m = model(&small(kind), 2);
        let c = clip(N, 20);
        let a = m.generate(&c, Mode::Eval).unwrap().frames;
        // New frames 2…5, and new state-actions for frames 0 and 5.
        let frames = Tensor::cat(
            &[c.frames.narrow(1, 0, CONTEXT).unwrap(), values(&[N, 4, 3, 64, 64], 99)],
            1,
        )
        .unwrap();
        let s = &c.state_actions;
        let sa = Tensor::cat(
            &[values(&[N, 1, SA], 98), s.narrow(1, 1, 4).unwrap(), values(&[N, 1, SA], 97)],
            1,
        )
        .unwrap();
        let b = m.generate(&Clip { frames, state_actions: sa }, Mode::Eval).unwrap().frames;
        assert_eq!(flat(&a), flat(&b), "{kind:?}");
        // The state-actions of the four steps do matter.
        let sa = Tensor::cat(&[s.narrow(1, 0, 2).unwrap(), values(&[N, 4, SA], 96)], 1).unwrap();
        let moved = Clip { frames: c.frames.clone(), state_actions: sa };
        let b = m.generate(&moved, Mode::Eval).unwrap().frames;
        assert!(max_abs_diff(&a, &b) > 0.0, "{kind:?}");
    }
}

#[test]
fn cdna_masks_forced_onto_the_copy_channel_reproduce_the_last_context_frame() {
    let arch = small(ModelKind::MultiCdna);
    let mut m = model(&arch, 3);
    let var = |m: &Multi, name: &str| {
        m.generator_vars().iter().find(|(n, _)| n == name).unwrap().1.clone()
    };
    let w = var(&m, "generator.masks.weight");
    w.set(&w.as_tensor().zeros_like().unwrap()).unwrap();
    let mut bias = vec![0f32; arch.cdna_kernels + 1];
    bias[0] = 50.0;
    var(&m, "generator.masks.bias")
        .set(&Tensor::new(bias.as_slice(), &Device::Cpu).unwrap())
        .unwrap();
    let c = clip(N, 30);
    let p = m.generate(&c, Mode::Train).unwrap().frames;
    let last = c.frames.narrow(1, 1, 1).unwrap();
    for t in 0..PREDICTED {
        let d = max_abs_diff(&p.narrow(1, t, 1).unwrap(), &last);
        assert!(d < 1e-5, "step {t}: {d}");
    }
}

fn params(vars: &[(String, Var)]) -> usize {
    vars.iter().map(|(_, v)| v.as_tensor().elem_count()).sum()
}

/// Σ over the layer list of the weight's elements, plus its bias's.
fn count(layers: &[(&[usize], bool)]) -> usize {
    layers
        .iter()
        .map(|(shape, bias)| shape.iter().product::<usize>() + if *bias { shape[0] } else { 0 })
        .sum()
}

#[test]
fn parameter_counts_follow_the_layer_lists_at_width_one() {
    // Width 1; the CDNA kernels 4×4 rather than 10×10, to keep the dense layer small.
    let (kernels, k) = (10, 4);
    let cdna = Architecture { cdna_k: k, ..Architecture::spec(ModelKind::MultiCdna) };
    let dna = Architecture::spec(ModelKind::MultiDna);
    let outputs = kernels * 4 * k * k;
    let cdna_g = count(&[
        (&[32, 3, 1, 3, 3], false),
        (&[64, 32, 1, 3, 3], false),
        (&[128, 64, 1, 3, 3], false),
        (&[256, 128, 1, 3, 3], false),
        (&[256, 256, 2, 3, 3], false),
        (&[outputs, 256 * 8 * 8 + 40], true),
        // Transposed: (in, out, …), the bias (none here) would be of `out`.
        (&[256 + 40, 256, 4, 1, 1], false),
        (&[256, 128, 1, 4, 4], false),
        (&[128, 64, 1, 4, 4], false),
        (&[64 + 2 * 32, 32, 1, 4, 4], false),
        (&[kernels + 1, 32, 1, 1, 1], true),
    ]) + 2 * (32 + 64 + 128 + 256 + 256 + 256 + 128 + 64 + 32);
    let dna_g = count(&[
        (&[32, 3, 1, 3, 3], false),
        (&[32, 32, 1, 3, 3], false),
        (&[64, 32, 1, 3, 3], false),
        (&[64, 64, 1, 3, 3], false),
        (&[64, 64, 2, 1, 1], false),
        (&[64 + 40, 64, 2, 1, 1], false),
    ]) + 64 * 100 * 2
        + 100
        + 2 * (32 + 32 + 64 + 64 + 64 + 64);
    let d = count(&[
        (&[32, 13, 1, 3, 3], true),
        (&[64, 32, 3, 3, 3], false),
        (&[128, 64, 3, 3, 3], false),
        (&[256, 128, 3, 3, 3], false),
        (&[1, 256, 1, 4, 4], true),
    ]) + 2 * (64 + 128 + 256);
    let m = model(&cdna, 4);
    assert_eq!(params(m.generator_vars()), cdna_g);
    assert_eq!(params(m.discriminator_vars()), d);
    let m = model(&dna, 4);
    assert_eq!(params(m.generator_vars()), dna_g);
    assert_eq!(params(m.discriminator_vars()), d);
}

#[test]
fn variables_are_named_and_initialized_by_the_conventions() {
    for kind in KINDS {
        let m = model(&small(kind), 5);
        let g: Vec<&str> = m.generator_vars().iter().map(|(n, _)| n.as_str()).collect();
        let d: Vec<&str> = m.discriminator_vars().iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(g[0], "generator.conv1.weight");
        assert!(g.contains(&"generator.deconv1.weight") && g.contains(&"generator.bn1.weight"));
        if kind == ModelKind::MultiCdna {
            for name in ["generator.dense.weight", "generator.masks.weight", "generator.masks.bias"]
            {
                assert!(g.contains(&name), "{name}");
            }
        }
        assert_eq!(d[..2], ["discriminator.conv1.weight", "discriminator.conv1.bias"]);
        assert!(d.iter().all(|n| n.starts_with("discriminator.")));
        assert!(g.iter().all(|n| n.starts_with("generator.")));
        for (name, v) in m.generator_vars().iter().chain(m.discriminator_vars()) {
            let x = flat(v.as_tensor());
            let mean = x.iter().sum::<f32>() / x.len() as f32;
            let is_bn = name.contains(".bn");
            if name.ends_with(".bias") {
                assert!(x.iter().all(|&v| v == 0.0), "{name}");
            } else if is_bn {
                assert!((mean - 1.0).abs() < 0.05, "{name}: γ ~ N(1, 0.02), mean {mean}");
            } else {
                let sd = (x.iter().map(|v| v * v).sum::<f32>() / x.len() as f32).sqrt();
                assert!(x.len() < 50 || (sd - 0.02).abs() < 0.005, "{name}: sd {sd}");
            }
        }
        // Every batch norm has running statistics, and they can be replaced.
        let mut m = m;
        let buffers = m.buffers();
        let bns = m
            .generator_vars()
            .iter()
            .chain(m.discriminator_vars())
            .filter(|(n, _)| n.contains(".bn") && n.ends_with(".weight"))
            .count();
        assert_eq!(buffers.len(), 2 * bns);
        let (name, t) = &buffers[buffers.len() - 1];
        assert!(m.set_buffer(name, (t + 1.0).unwrap()));
        assert!(!m.set_buffer("generator.nothing.running_mean", t.clone()));
        let after = m.buffers();
        assert_eq!(flat(&after[after.len() - 1].1), flat(&(t + 1.0).unwrap()));
    }
}

/// Generator and discriminator outputs of a fresh model in train mode.
fn outputs(kind: ModelKind, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut m = model(&small(kind), seed);
    let c = clip(N, 40);
    let p = m.generate(&c, Mode::Train).unwrap().frames;
    let logits = m.discriminate(&c, &p, Mode::Train, false).unwrap();
    (flat(&p), flat(&logits))
}

#[test]
fn outputs_depend_on_the_seed_only_not_on_the_thread_count() {
    for kind in KINDS {
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        let one = pool(1).install(|| outputs(kind, 7));
        let two = pool(2).install(|| outputs(kind, 7));
        assert_eq!(one, two, "{kind:?}");
        assert_eq!(outputs(kind, 7), one, "{kind:?}");
        assert_ne!(outputs(kind, 8).0, one.0, "{kind:?}: another seed, another model");
    }
}

#[test]
fn in_eval_mode_a_clip_does_not_depend_on_the_rest_of_its_batch() {
    for kind in KINDS {
        let mut m = model(&small(kind), 9);
        let c = clip(N, 50);
        // A training step first, so that the running statistics are not the initial ones.
        m.generate(&c, Mode::Train).unwrap();
        m.discriminate(&c, &future(&c), Mode::Train, false).unwrap();
        let batch = m.generate(&c, Mode::Eval).unwrap().frames;
        let logits = m.discriminate(&c, &future(&c), Mode::Eval, false).unwrap();
        for i in 0..N {
            let alone = m.generate(&one(&c, i), Mode::Eval).unwrap().frames;
            let d = max_abs_diff(&batch.narrow(0, i, 1).unwrap(), &alone);
            assert!(d <= 1e-6, "{kind:?} clip {i}: {d}");
            let ci = one(&c, i);
            let l = m.discriminate(&ci, &future(&ci), Mode::Eval, false).unwrap();
            let d = max_abs_diff(&logits.narrow(0, i, 1).unwrap(), &l);
            assert!(d <= 1e-6, "{kind:?} clip {i}: logit {d}");
        }
    }
}

#[test]
fn a_frozen_discriminator_passes_gradients_to_the_future_only() {
    for kind in KINDS {
        let mut m = model(&small(kind), 11);
        let c = clip(N, 60);
        for frozen in [true, false] {
            let fut = Var::from_tensor(&future(&c)).unwrap();
            let logits = m.discriminate(&c, fut.as_tensor(), Mode::Train, frozen).unwrap();
            let grads = logits.sum_all().unwrap().backward().unwrap();
            let g = grads.get(fut.as_tensor()).expect("a gradient for the future frames");
            assert!(flat(g).iter().any(|v| *v != 0.0));
            for (name, v) in m.discriminator_vars() {
                assert_eq!(grads.get(v.as_tensor()).is_some(), !frozen, "{name}, frozen {frozen}");
            }
            assert!(m.generator_vars().iter().all(|(_, v)| grads.get(v.as_tensor()).is_none()));
        }
    }
}

#[test]
fn generator_gradients_reach_every_generator_variable() {
    for kind in KINDS {
        let mut m = model(&small(kind), 12);
        let c = clip(N, 70);
        let p = m.generate(&c, Mode::Train).unwrap().frames;
        let logits = m.discriminate(&c, &p, Mode::Train, true).unwrap();
        let loss = (logits.sum_all().unwrap()
            + (p - future(&c)).unwrap().sqr().unwrap().mean_all())
        .unwrap();
        let grads = loss.backward().unwrap();
        for (name, v) in m.generator_vars() {
            assert!(grads.get(v.as_tensor()).is_some(), "{kind:?}: {name}");
        }
    }
}

#[test]
fn the_discriminator_ignores_the_last_action_but_not_the_last_state() {
    let mut m = model(&small(ModelKind::MultiDna), 13);
    let c = clip(N, 80);
    let base = m.discriminate(&c, &future(&c), Mode::Eval, false).unwrap();
    let s = &c.state_actions;
    let with_last = |last: Tensor| Clip {
        frames: c.frames.clone(),
        state_actions: Tensor::cat(&[s.narrow(1, 0, 5).unwrap(), last], 1).unwrap(),
    };
    let action = Tensor::cat(
        &[s.narrow(1, 5, 1).unwrap().narrow(2, 0, STATE).unwrap(), values(&[N, 1, 5], 81)],
        2,
    )
    .unwrap();
    let l = m.discriminate(&with_last(action), &future(&c), Mode::Eval, false).unwrap();
    assert_eq!(flat(&base), flat(&l));
    let state = Tensor::cat(
        &[values(&[N, 1, 5], 82), s.narrow(1, 5, 1).unwrap().narrow(2, STATE, 5).unwrap()],
        2,
    )
    .unwrap();
    let l = m.discriminate(&with_last(state), &future(&c), Mode::Eval, false).unwrap();
    assert!(max_abs_diff(&base, &l) > 0.0);
}
