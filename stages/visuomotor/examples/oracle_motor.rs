//! How well the motor network does with a perfect task-focused latent: instead of the VAE-GAN's
//! z it reads the teacher's attention map of the target (the 28×28 segmentation average-pooled
//! to 7×7), so what is left to learn is the motor network's own part. Demonstrations are made
//! here (benign, 32×32), the network (the spec's size, with proprioception) is trained on them,
//! and closed-loop success is counted on fresh scenes, with the mean size of the joint change
//! per frame that the network commands and that the expert would command from the same state.
//! Prints one JSON object.
//!
//! `cargo run --release --example oracle_motor -- [demos per pair] [iterations] [episodes]
//! [dropout] [trim] [mean]`: defaults 2, 1000, 24, 0.5 (the spec's), 0, 0; with trim 1 the
//! trailing frames where the expert's arm holds still are dropped from training, but two; with
//! mean 1 the network acts on the mixture's mean instead of its most probable component's.
//! `[rounds] [episodes per round]` (default 0, 60): DAgger rounds, each running the network in
//! closed loop on fresh scenes with the expert labelling every visited state (its commanded
//! change from there), adding those sequences to the data and training `iterations` more.

use candle_core::{Device, Tensor};
use visuomotor::model::motor::MotorConfig;
use visuomotor::model::motor_train::{MotorTrainer, Sequence};
use visuomotor::model::net::{Cell, Rollout};
use visuomotor::policy::{motor_input, one_hots, ONE_HOTS};
use visuomotor::sim::arm::Joints;
use visuomotor::sim::attention::{segmentation, CELLS};
use visuomotor::sim::expert::Expert;
use visuomotor::sim::objects::{Color, ObjectKind};
use visuomotor::sim::rng::Purpose;
use visuomotor::sim::runner::{run_episode, Observation, Policy, RunConfig};
use visuomotor::sim::task::{cycled_scene, Scene, TaskKind};
use visuomotor::sim::{demo_specs, demos, Demo, DemoConfig};

const POOL: usize = 7;

/// The 28×28 map average-pooled to 7×7, in [0, 1].
fn pooled(attention: &[u8; CELLS]) -> Vec<f32> {
    let (side, k) = (28, 28 / POOL);
    (0..POOL * POOL)
        .map(|c| {
            let (r, q) = (c / POOL, c % POOL);
            let s: u32 = (r * k..(r + 1) * k)
                .flat_map(|y| (q * k..(q + 1) * k).map(move |x| attention[y * side + x] as u32))
                .sum();
            s as f32 / (k * k) as f32 / 255.0
        })
        .collect()
}

/// Mean absolute change of the joints from `now` to `to`.
fn change(now: &Joints, to: &Joints) -> f32 {
    now.iter().zip(to).map(|(a, b)| (a - b).abs()).sum::<f32>() / 7.0
}

/// The motor network on the oracle latent, acting; the expert shadowing from the same state.
struct Oracle<'a> {
    trainer: &'a MotorTrainer,
    scene: &'a Scene,
    memory: Rollout,
    expert: Expert,
    /// Per frame: the network's change, the expert's.
    changes: Vec<(f32, f32)>,
    /// Act on the mixture's mean instead of its mode.
    mean: bool,
    /// The states visited, labelled by the expert: the network's input, the expert's change.
    labelled: Sequence,
}

impl Policy for Oracle<'_> {
    fn act(&mut self, obs: &Observation) -> Joints {
        let z = pooled(&segmentation(self.scene, obs.world, 0));
        let input = motor_input(&z, Some(&obs.joints), &one_hots(&self.scene.task));
        let width = self.trainer.motor.config().input;
        let x = Tensor::from_vec(input.clone(), (1, width), &Device::Cpu).expect("the input");
        let mixture = self.trainer.motor.step(&x, &mut self.memory).expect("a step");
        let d = if self.mean {
            let w = candle_nn::ops::softmax_last_dim(&mixture.logits).expect("the weights");
            let m = w.unsqueeze(2).and_then(|w| w.broadcast_mul(&mixture.means)?.sum(1));
            m.and_then(|m| m.flatten_all()?.to_vec1::<f32>()).expect("the mean")
        } else {
            mixture.mode().and_then(|m| m.flatten_all()?.to_vec1::<f32>()).expect("the mode")
        };
        let next: Joints = std::array::from_fn(|k| obs.joints[k] + d[k]);
        let wanted = self.expert.act(obs);
        self.changes.push((change(&obs.joints, &next), change(&obs.joints, &wanted)));
        self.labelled.inputs.push(input);
        self.labelled.targets.push(std::array::from_fn(|k| wanted[k] - obs.joints[k]));
        next
    }
}

/// A demonstration as training data: oracle latents and joint changes, without the trailing
/// still frames (but two) when `trim`.
fn sequence(d: &Demo, trim: bool) -> Sequence {
    let hot = one_hots(&d.task);
    let still = |k: usize| change(&d.steps[k].joints, &d.steps[k - 1].joints) < 1e-3 / 7.0;
    let mut n = d.steps.len();
    while trim && n > 3 && still(n - 1) && still(n - 2) && still(n - 3) {
        n -= 1;
    }
    let steps = &d.steps[..n];
    Sequence {
        inputs: steps[..n - 1]
            .iter()
            .map(|s| motor_input(&pooled(&s.attention), Some(&s.joints), &hot))
            .collect(),
        targets: steps
            .windows(2)
            .map(|w| std::array::from_fn(|k| w[1].joints[k] - w[0].joints[k]))
            .collect(),
    }
}

/// Closed-loop episodes `0..episodes` of [`cycled_scene`] under `seed`: successes per task,
/// the summed changes per frame, and the expert-labelled visited states.
fn closed_loop(
    trainer: &MotorTrainer,
    seed: u64,
    episodes: u32,
    mean: bool,
) -> ([u32; 2], Vec<(f32, f32)>, Vec<Sequence>) {
    let run = RunConfig { resolution: 32, ..RunConfig::default() };
    let mut successes = [0u32; 2];
    let mut sums = vec![(0f32, 0f32); run.length];
    let mut visited = Vec::new();
    for id in 0..episodes {
        let (scene, key) = cycled_scene(seed, id);
        let mut policy = Oracle {
            trainer,
            scene: &scene,
            memory: trainer.motor.rollout(1).expect("a rollout"),
            expert: Expert::new(scene.task, key.stream(Purpose::Expert)),
            changes: Vec::new(),
            mean,
            labelled: Sequence { inputs: Vec::new(), targets: Vec::new() },
        };
        successes[id as usize % 2] += run_episode(&scene, &key, &run, &mut policy).success as u32;
        for (s, c) in sums.iter_mut().zip(&policy.changes) {
            *s = (s.0 + c.0, s.1 + c.1);
        }
        let mut l = policy.labelled;
        // The last frame's answer is never acted on.
        l.inputs.pop();
        l.targets.pop();
        visited.push(l);
    }
    (successes, sums, visited)
}

fn main() {
    let args: Vec<f64> =
        std::env::args().skip(1).map(|a| a.parse().expect("numeric arguments")).collect();
    let arg = |k: usize, default: f64| args.get(k).copied().unwrap_or(default);
    let per_pair = arg(0, 2.0) as u32;
    let iterations = arg(1, 1000.0) as u64;
    let episodes = arg(2, 24.0) as u32;
    let dropout = arg(3, 0.5);
    let trim = arg(4, 0.0) != 0.0;
    let mean = arg(5, 0.0) != 0.0;
    let rounds = arg(6, 0.0) as u64;
    let dagger_episodes = arg(7, 60.0) as u32;
    let config = DemoConfig { resolution: 32, ..DemoConfig::default() };
    let specs = demo_specs(&TaskKind::ALL, &ObjectKind::ALL, &Color::ALL, per_pair);
    let made = demos(&config, 1, &specs);
    let mut data: Vec<Sequence> = made.iter().map(|d| sequence(d, trim)).collect();
    let frames: usize = data.iter().map(|s| s.targets.len()).sum();
    let motor = MotorConfig { dropout, ..MotorConfig::spec(POOL * POOL + 7 + ONE_HOTS) };
    let mut trainer = MotorTrainer::new(motor, Cell::Lstm, 20, 1e-3, 1, &Device::Cpu)
        .expect("the trainer")
        .with_proprioception(true);
    let mut nll = Vec::new();
    for _ in 0..iterations {
        nll.push(trainer.train_step(&data, 16).expect("a training step"));
    }
    // DAgger: the expert labels the states the network visits, which join the training data.
    for round in 0..rounds {
        let (_, _, visited) = closed_loop(&trainer, 1000 + round, dagger_episodes, mean);
        data.extend(visited);
        for _ in 0..iterations {
            nll.push(trainer.train_step(&data, 16).expect("a training step"));
        }
    }
    let (successes, sums, _) = closed_loop(&trainer, 77, episodes, mean);
    let n = episodes.max(1) as f32;
    let last = &nll[nll.len().saturating_sub(50)..];
    let json = serde_json::json!({
        "demos": made.len(),
        "training_frames": frames,
        "dropout": dropout,
        "trim": trim,
        "dagger_rounds": rounds,
        "dagger_episodes": dagger_episodes,
        "action": if mean { "mean" } else { "mode" },
        "iterations": iterations,
        "nll_first": nll.first(),
        "nll_last50": last.iter().sum::<f32>() / last.len().max(1) as f32,
        "episodes": episodes,
        "pick_successes": successes[0],
        "push_successes": successes[1],
        "network_change_per_frame": sums.iter().map(|s| s.0 / n).collect::<Vec<_>>(),
        "expert_change_per_frame": sums.iter().map(|s| s.1 / n).collect::<Vec<_>>(),
    });
    println!("{json}");
}
