//! The scripted expert succeeds in benign episodes, and closed-loop it recovers from physical
//! disturbances that defeat a blind replay of its own joints.

use std::collections::BTreeMap;

use visuomotor::sim::expert::Expert;
use visuomotor::sim::objects::{Color, ObjectKind};
use visuomotor::sim::rng::{EpisodeKey, Purpose};
use visuomotor::sim::runner::{run_episode, Condition, Outcome, Replay, RunConfig};
use visuomotor::sim::task::{draw_scene, Scene, TaskKind};

pub fn scene(kind: TaskKind, key: &EpisodeKey) -> Scene {
    let object = ObjectKind::ALL[key.id as usize % 6];
    let color = Color::ALL[(key.id as usize / 6) % 5];
    draw_scene(kind, object, color, [1, 3], &mut key.stream(Purpose::Scene))
}

pub fn expert_run(kind: TaskKind, key: &EpisodeKey, config: &RunConfig) -> (Scene, Outcome) {
    let scene = scene(kind, key);
    let mut expert = Expert::new(scene.task, key.stream(Purpose::Expert));
    let outcome = run_episode(&scene, key, config, &mut expert);
    (scene, outcome)
}

fn key(id: u32) -> EpisodeKey {
    EpisodeKey { seed: 17, id, attempt: 0 }
}

/// Successes per object over `n` episodes (objects in turn, colors in turn).
fn success(kind: TaskKind, n: u32, config: &RunConfig) -> (u32, BTreeMap<&'static str, [u32; 2]>) {
    let mut per = BTreeMap::new();
    let mut total = 0;
    for id in 0..n {
        let (scene, out) = expert_run(kind, &key(id), config);
        let e = per.entry(scene.task.object().name()).or_insert([0, 0]);
        e[1] += 1;
        if out.success {
            e[0] += 1;
            total += 1;
        }
    }
    (total, per)
}

#[test]
fn the_expert_picks_in_at_least_95_percent_of_benign_episodes() {
    let (ok, per) = success(TaskKind::Pick, 200, &RunConfig::default());
    assert!(ok >= 190, "pick: {ok}/200 {per:?}");
    assert!(per.values().all(|[s, n]| *s * 10 >= *n * 9), "pick per object: {per:?}");
}

#[test]
fn the_expert_pushes_in_at_least_95_percent_of_benign_episodes() {
    let (ok, per) = success(TaskKind::Push, 200, &RunConfig::default());
    assert!(ok >= 190, "push: {ok}/200 {per:?}");
    assert!(per.values().all(|[s, n]| *s * 10 >= *n * 9), "push per object: {per:?}");
}

/// The physical disturbance changes the outcome: the expert's joints of the benign run,
/// replayed blindly under it, fail far more often than the expert in the loop.
#[test]
fn closed_loop_recovers_from_physical_disturbances_that_defeat_a_blind_replay() {
    for kind in TaskKind::ALL {
        let physical = RunConfig { condition: Condition::Physical, ..RunConfig::default() };
        let benign = RunConfig { record: true, ..RunConfig::default() };
        let (mut closed, mut blind, mut disturbed) = (0, 0, 0);
        let n = 48;
        for id in 0..n {
            let (scene, out) = expert_run(kind, &key(1000 + id), &physical);
            closed += out.success as u32;
            disturbed += out.disturbed as u32;
            let (_, recorded) = expert_run(kind, &key(1000 + id), &benign);
            assert!(recorded.success, "{kind:?} {id}: the benign run succeeds");
            let mut replay = Replay { joints: recorded.steps.iter().map(|s| s.joints).collect() };
            let out = run_episode(&scene, &key(1000 + id), &physical, &mut replay);
            blind += out.success as u32;
        }
        assert_eq!(disturbed, n, "{kind:?}: every episode was disturbed");
        assert!(closed * 10 >= n * 9, "{kind:?}: closed loop {closed}/{n}");
        assert!(blind * 4 <= closed * 3, "{kind:?}: blind {blind}/{n} vs closed {closed}/{n}");
    }
}

/// A visual disturbance changes the frames, not the physics: the expert (which reads the
/// true state) does exactly what it does in the benign run.
#[test]
fn visual_disturbances_change_the_frames_only() {
    let visual = RunConfig { condition: Condition::Visual, record: true, ..RunConfig::default() };
    let benign = RunConfig { record: true, ..RunConfig::default() };
    for id in 0..6 {
        let (_, a) = expert_run(TaskKind::Pick, &key(2000 + id), &benign);
        let (_, b) = expert_run(TaskKind::Pick, &key(2000 + id), &visual);
        let joints = |o: &Outcome| o.steps.iter().map(|s| s.joints).collect::<Vec<_>>();
        assert_eq!(joints(&a), joints(&b));
        assert_eq!(a.target, b.target);
        let changed = a.steps.iter().zip(&b.steps).filter(|(x, y)| x.image != y.image).count();
        assert!(changed >= 10, "{id}: {changed} frames differ");
    }
}
