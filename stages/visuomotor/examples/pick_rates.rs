//! Measures the scripted expert's success per task, object and condition in pick_sim, and a
//! blind replay of its benign joints under the physical disturbance (the numbers behind the
//! acceptance tests).
//!
//! `cargo run --release --example pick_rates -- [episodes per task] [length]`

use std::collections::BTreeMap;

use visuomotor::sim::expert::Expert;
use visuomotor::sim::objects::{Color, ObjectKind};
use visuomotor::sim::rng::{EpisodeKey, Purpose};
use visuomotor::sim::runner::{run_episode, Condition, Replay, RunConfig};
use visuomotor::sim::task::{draw_scene, TaskKind};

fn main() {
    let mut args = std::env::args().skip(1);
    let n: u32 = args.next().and_then(|a| a.parse().ok()).unwrap_or(120);
    let length: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(40);
    for kind in TaskKind::ALL {
        for condition in Condition::ALL {
            let config = RunConfig { condition, length, ..RunConfig::default() };
            let benign = RunConfig { condition: Condition::Benign, record: true, ..config.clone() };
            let mut per: BTreeMap<&str, [u32; 3]> = BTreeMap::new();
            for id in 0..n {
                let key = EpisodeKey { seed: 17, id, attempt: 0 };
                let object = ObjectKind::ALL[id as usize % 6];
                let color = Color::ALL[(id as usize / 6) % 5];
                let scene =
                    draw_scene(kind, object, color, [1, 3], &mut key.stream(Purpose::Scene));
                let mut expert = Expert::new(scene.task, key.stream(Purpose::Expert));
                let closed = run_episode(&scene, &key, &config, &mut expert);
                let mut expert = Expert::new(scene.task, key.stream(Purpose::Expert));
                let recorded = run_episode(&scene, &key, &benign, &mut expert);
                let mut replay =
                    Replay { joints: recorded.steps.iter().map(|s| s.joints).collect() };
                let blind = run_episode(&scene, &key, &config, &mut replay);
                let e = per.entry(object.name()).or_default();
                e[0] += closed.success as u32;
                e[1] += blind.success as u32;
                e[2] += 1;
            }
            let tot = per.values().fold([0; 3], |a, v| [a[0] + v[0], a[1] + v[1], a[2] + v[2]]);
            println!(
                "{} {}: expert {}/{} replay {}/{}  {:?}",
                kind.name(),
                condition.name(),
                tot[0],
                tot[2],
                tot[1],
                tot[2],
                per
            );
        }
    }
}
