//! Where a learned policy goes wrong: for fresh benign scenes, the expert and the learned
//! policy see the same frames, one of them acting and the other shadowing, and the mean
//! absolute difference of their joint targets is printed per frame: with the expert acting it
//! is the motor network's fit on the expert's own trajectories (teacher forcing), with the
//! learned policy acting it is how far its trajectory drifts from what the expert would do.
//!
//! `cargo run --release --example policy_trace -- ENCODER.ckpt MOTOR.ckpt [episodes]`
//! (checkpoints as `pipeline export` writes them).

use candle_core::Device;
use visuomotor::model::motor_train::MotorTrainer;
use visuomotor::model::vaegan::VaeGan;
use visuomotor::policy::LearnedPolicy;
use visuomotor::sim::arm::Joints;
use visuomotor::sim::expert::Expert;
use visuomotor::sim::rng::Purpose;
use visuomotor::sim::runner::{run_episode, Observation, Policy, RunConfig};
use visuomotor::sim::task::cycled_scene;

/// Two policies on one observation: `acting` drives, `shadow` only answers.
struct Pair<'a> {
    acting: &'a mut dyn Policy,
    shadow: &'a mut dyn Policy,
    differences: Vec<f32>,
}

impl Policy for Pair<'_> {
    fn act(&mut self, obs: &Observation) -> Joints {
        let a = self.acting.act(obs);
        let b = self.shadow.act(obs);
        self.differences.push(a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum::<f32>() / 7.0);
        a
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [enc, mot, rest @ ..] = args.as_slice() else {
        eprintln!("usage: policy_trace ENCODER.ckpt MOTOR.ckpt [episodes]");
        std::process::exit(2);
    };
    let episodes: u32 = rest.first().and_then(|a| a.parse().ok()).unwrap_or(12);
    let device = Device::Cpu;
    let enc = std::fs::read(enc).expect("the encoder's checkpoint");
    let mot = std::fs::read(mot).expect("the motor network's checkpoint");
    let trainer = MotorTrainer::from_bytes(&mot, &device).expect("a motor checkpoint");
    let (motor, own) = (trainer.motor, trainer.proprioception);
    let mut vaegan = VaeGan::from_bytes(&enc, &device).expect("a VAE-GAN checkpoint");
    let config = RunConfig { resolution: vaegan.config.resolution, ..RunConfig::default() };
    let mut sums = [vec![0f32; config.length], vec![0f32; config.length]];
    let mut successes = [0u32; 2];
    for id in 0..episodes {
        let (scene, key) = cycled_scene(99, id);
        for (k, sum) in sums.iter_mut().enumerate() {
            let mut expert = Expert::new(scene.task, key.stream(Purpose::Expert));
            let mut learned =
                LearnedPolicy::new(&mut vaegan, &motor, own, &scene.task).expect("matching sizes");
            let mut pair = if k == 0 {
                Pair { acting: &mut expert, shadow: &mut learned, differences: Vec::new() }
            } else {
                Pair { acting: &mut learned, shadow: &mut expert, differences: Vec::new() }
            };
            let outcome = run_episode(&scene, &key, &config, &mut pair);
            successes[k] += outcome.success as u32;
            for (s, d) in sum.iter_mut().zip(&pair.differences) {
                *s += d;
            }
        }
    }
    let mean = |v: &[f32]| v.iter().map(|s| s / episodes as f32).collect::<Vec<_>>();
    let json = serde_json::json!({
        "episodes": episodes,
        "expert_acting": { "successes": successes[0], "difference_per_frame": mean(&sums[0]) },
        "learned_acting": { "successes": successes[1], "difference_per_frame": mean(&sums[1]) },
    });
    println!("{json}");
}
