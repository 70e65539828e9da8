//! Closed-loop episodes per second in pick_sim (`specs/visuomotor.md`, the benchmark):
//! the scripted expert, and the learned policy at the spec's sizes (a width-1 sagan VAE-GAN's
//! encoder at 64×64 and the 3×64 LSTM motor network with 32 components, freshly initialized:
//! the cost of a step does not depend on the weights), 40 frames an episode, benign, one thread
//! per episode in sequence. Prints one JSON object.
//!
//! `cargo run --release --example bench_closed_loop -- [episodes] [resolution]`

use std::time::Instant;

use candle_core::Device;
use train::Init;
use visuomotor::model::motor::MotorConfig;
use visuomotor::model::net::{Cell, MotorNet};
use visuomotor::model::vaegan::{Gan, VaeGan, VaeGanConfig};
use visuomotor::policy::{LearnedPolicy, ONE_HOTS};
use visuomotor::sim::expert::Expert;
use visuomotor::sim::objects::{Color, ObjectKind};
use visuomotor::sim::rng::{EpisodeKey, Purpose};
use visuomotor::sim::runner::{run_episode, RunConfig};
use visuomotor::sim::task::{draw_scene, TaskKind};

fn main() {
    let mut args = std::env::args().skip(1);
    let episodes: u32 = args.next().and_then(|a| a.parse().ok()).unwrap_or(12);
    let resolution: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(64);
    let device = Device::Cpu;
    let config = RunConfig { resolution, ..RunConfig::default() };
    let scene = |id: u32| {
        let key = EpisodeKey { seed: 5, id, attempt: 0 };
        let kind = TaskKind::ALL[id as usize % 2];
        let object = ObjectKind::ALL[id as usize % 6];
        let color = Color::ALL[id as usize % 5];
        (draw_scene(kind, object, color, [1, 3], &mut key.stream(Purpose::Scene)), key)
    };
    let t = Instant::now();
    let mut expert_ok = 0;
    for id in 0..episodes {
        let (s, key) = scene(id);
        let mut expert = Expert::new(s.task, key.stream(Purpose::Expert));
        expert_ok += run_episode(&s, &key, &config, &mut expert).success as u32;
    }
    let expert_s = t.elapsed().as_secs_f64();
    let vconfig = VaeGanConfig { resolution, ..VaeGanConfig::spec(Gan::Sagan, 1.0) };
    let mut vaegan = VaeGan::new(vconfig, 1, &device).expect("the spec's VAE-GAN");
    let motor = MotorNet::new(
        &mut Init::new(1, &device),
        MotorConfig::spec(vconfig.latent + ONE_HOTS),
        Cell::Lstm,
    )
    .expect("the spec's motor network");
    let t = Instant::now();
    for id in 0..episodes {
        let (s, key) = scene(id);
        let mut policy =
            LearnedPolicy::new(&mut vaegan, &motor, false, &s.task).expect("matching sizes");
        run_episode(&s, &key, &config, &mut policy);
        assert!(policy.error.is_none(), "{:?}", policy.error);
    }
    let learned_s = t.elapsed().as_secs_f64();
    let json = serde_json::json!({
        "bench": "closed_loop",
        "episodes": episodes,
        "frames_per_episode": config.length,
        "resolution": resolution,
        "threads": rayon::current_num_threads(),
        "expert": { "seconds": expert_s, "episodes_per_s": episodes as f64 / expert_s, "successes": expert_ok },
        "learned_sagan_width1_lstm3x64": { "seconds": learned_s, "episodes_per_s": episodes as f64 / learned_s },
    });
    println!("{json}");
}
