//! The simulator's invariants (`specs/video.md`, acceptance): objects move only while touched
//! and come to rest after; no interpenetration beyond a tolerance; the novel split shares no
//! shape family or palette with train; the same bytes whatever the thread count.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use video::sim::scene::{
    draw_scene, Family, ObjectSpec, Texture, COLOR_JITTER, NOVEL_PALETTE, SEEN_PALETTE,
};
use video::sim::world::World;
use video::sim::{
    simulate, simulate_many, simulate_observed, Frame, SimConfig, Split, Z_DOWN, Z_UP,
};

fn config(split: Split) -> SimConfig {
    SimConfig { split, ..SimConfig::default() }
}

/// Distance (within which shapes count as touching) for the motion invariants.
const GAP: f32 = 2e-3;

#[test]
fn objects_move_only_while_touched_and_come_to_rest() {
    let (mut checked_still, mut checked_rest, mut moved) = (0usize, 0usize, 0usize);
    for split in [Split::Train, Split::TestNovel] {
        for seq in 0..6 {
            let mut prev_touch: Option<Vec<bool>> = None;
            let mut untouched = Vec::new();
            let mut observe = |s: &video::sim::Substep| {
                let world = s.world;
                let now = world.touched(GAP);
                let before = prev_touch.take().unwrap_or_else(|| vec![false; world.len()]);
                untouched.resize(world.len(), 0usize);
                for i in 0..world.len() {
                    let touched = now[i] || before[i];
                    untouched[i] = if touched { 0 } else { untouched[i] + 1 };
                    let (pose0, vel0) = s.before[i];
                    let pose1 = world.pose(i);
                    let shift = (0..3).map(|k| (pose1[k] - pose0[k]).abs()).fold(0.0, f32::max);
                    if touched {
                        if shift > 1e-4 {
                            moved += 1;
                        }
                        continue;
                    }
                    if vel0 == [0.0; 3] {
                        // At rest and untouched: it stays where it is.
                        assert!(
                            shift < 1e-6,
                            "{split:?} seq {seq} object {i} moved {shift} untouched"
                        );
                        checked_still += 1;
                    }
                    if untouched[i] >= 40 {
                        // Untouched for 0.4 s: table friction has stopped it.
                        assert_eq!(world.velocity(i), [0.0; 3], "{split:?} seq {seq} object {i}");
                        checked_rest += 1;
                    }
                }
                prev_touch = Some(now);
            };
            simulate_observed(&config(split), 11, seq, &mut observe);
        }
    }
    assert!(
        checked_still > 2_000 && checked_rest > 2_000 && moved > 100,
        "{checked_still} {checked_rest} {moved}"
    );
}

fn box_spec(x: f32, y: f32) -> ObjectSpec {
    ObjectSpec {
        family: Family::Box,
        parts: Family::Box.parts(0.05, 0.8),
        pose: [x, y, 0.3],
        density: 1.0,
        table_friction: 0.5,
        friction: 0.4,
        color: [200, 40, 40],
        texture: Texture::Solid,
    }
}

#[test]
fn a_pushed_box_stops_soon_after_the_pusher_leaves() {
    // The pusher sweeps from the left through a box at the origin at 0.3 m/s, then lifts.
    let dt = 0.01;
    let mut world = World::new(&[box_spec(0.0, 0.0)], [-0.2, 0.0], dt);
    let mut x = -0.2f32;
    while x < 0.05 {
        x += 0.003;
        world.step([x, 0.0], true);
    }
    let pushed = world.pose(0);
    assert!(pushed[0] > 0.05, "the box was pushed: {pushed:?}");
    assert!(world.velocity(0)[0] > 0.0);
    // Lift and wait: μ·g = 4.9 m/s² stops 0.3 m/s within 0.07 s.
    let mut stopped_at = None;
    for k in 0..100 {
        world.step([x, 0.0], false);
        if stopped_at.is_none() && world.velocity(0) == [0.0; 3] {
            stopped_at = Some(k);
        }
    }
    let k = stopped_at.expect("the box stops");
    assert!(k <= 12, "stopped after {k} steps");
    let rest = world.pose(0);
    for _ in 0..50 {
        world.step([x, 0.0], false);
    }
    assert_eq!(world.pose(0), rest);
    // It slid a little after the pusher left, but not far.
    assert!(rest[0] - pushed[0] < 0.02, "{pushed:?} → {rest:?}");
}

#[test]
fn no_interpenetration_beyond_a_tolerance() {
    let mut worst = 0.0f32;
    for split in Split::ALL {
        for seq in 0..8 {
            simulate_observed(&config(split), 5, seq, &mut |s| {
                worst = worst.max(s.world.max_penetration());
            });
        }
    }
    // 4 mm: a quarter of a 64×64 pixel (1.56 cm); `examples/probe_contacts` measures 3 mm
    // (pusher against object) and 0.01 mm (object against object) on these sequences.
    assert!(worst < 4e-3, "deepest penetration {worst} m");
}

#[test]
fn novel_split_shares_no_family_or_palette_with_train() {
    let scenes = |split: Split| -> Vec<ObjectSpec> {
        (0..300u64)
            .flat_map(|s| draw_scene(split, [1, 4], &mut ChaCha8Rng::seed_from_u64(s)).objects)
            .collect()
    };
    let near = |c: [u8; 3], base: [u8; 3]| {
        c.iter().zip(base).all(|(&a, b)| (a as i16 - b as i16).abs() <= COLOR_JITTER as i16)
    };
    let train = scenes(Split::Train);
    let seen = scenes(Split::TestSeen);
    let novel = scenes(Split::TestNovel);
    let families = |objs: &[ObjectSpec]| {
        let mut f: Vec<Family> = objs.iter().map(|o| o.family).collect();
        f.sort();
        f.dedup();
        f
    };
    assert_eq!(families(&train), Family::SEEN.to_vec());
    assert_eq!(families(&seen), Family::SEEN.to_vec());
    let mut novel_families = Family::NOVEL.to_vec();
    novel_families.sort();
    assert_eq!(families(&novel), novel_families);
    for o in train.iter().chain(&seen) {
        assert!(SEEN_PALETTE.colors.iter().any(|&b| near(o.color, b)));
        assert!(!NOVEL_PALETTE.colors.iter().any(|&b| near(o.color, b)));
        assert_eq!(o.texture, Texture::Solid);
    }
    for o in &novel {
        assert!(NOVEL_PALETTE.colors.iter().any(|&b| near(o.color, b)));
        assert!(!SEEN_PALETTE.colors.iter().any(|&b| near(o.color, b)), "{:?}", o.color);
        assert!(matches!(o.texture, Texture::Stripes { .. }));
    }
    // No novel color can come within reach of a seen one at all (twice the jitter apart).
    for s in SEEN_PALETTE.colors {
        for n in NOVEL_PALETTE.colors {
            let d = s.iter().zip(n).map(|(&a, &b)| (a as i16 - b as i16).abs()).max().unwrap();
            assert!(d > 2 * COLOR_JITTER as i16, "{s:?} {n:?}");
        }
    }
}

fn bits(frames: &[Vec<Frame>]) -> Vec<u8> {
    let mut out = Vec::new();
    for seq in frames {
        for f in seq {
            out.extend_from_slice(&f.image);
            for v in f.state.iter().chain(&f.action) {
                out.extend_from_slice(&v.to_bits().to_le_bytes());
            }
            for o in &f.objects {
                out.extend_from_slice(&o.id.to_le_bytes());
                for v in [o.x, o.y, o.theta] {
                    out.extend_from_slice(&v.to_bits().to_le_bytes());
                }
            }
        }
    }
    out
}

#[test]
fn identical_bytes_with_one_or_two_threads() {
    let ids: Vec<u32> = (0..6).collect();
    for split in [Split::Train, Split::TestNovel] {
        let c = SimConfig { length: 12, ..config(split) };
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        let one = pool(1).install(|| bits(&simulate_many(&c, 3, &ids)));
        let two = pool(2).install(|| bits(&simulate_many(&c, 3, &ids)));
        assert_eq!(one, two);
        assert_ne!(one, bits(&simulate_many(&c, 4, &ids)));
    }
}

#[test]
fn frames_are_consistent() {
    for split in Split::ALL {
        let frames = simulate(&config(split), 2, 7);
        assert_eq!(frames.len(), 30);
        let n = frames[0].objects.len();
        assert!((1..=4).contains(&n));
        for (t, f) in frames.iter().enumerate() {
            assert_eq!(f.image.len(), 64 * 64 * 3);
            assert_eq!(f.objects.len(), n);
            assert!(f.state[2] >= Z_DOWN && f.state[2] <= Z_UP);
            assert!(f.state[0].abs() <= 0.3 && f.state[1].abs() <= 0.3);
            if t + 1 < frames.len() {
                // The kinematic pusher reaches every commanded pose.
                assert_eq!(f.action, frames[t + 1].state, "frame {t}");
            }
        }
    }
}

#[test]
fn the_policy_pushes_objects() {
    // Most sequences see an object displaced by more than 3 cm.
    let pushed = (0..20)
        .filter(|&seq| {
            let frames = simulate(&config(Split::Train), 9, seq);
            let (first, last) = (&frames[0].objects, &frames[29].objects);
            first
                .iter()
                .zip(last)
                .any(|(a, b)| ((a.x - b.x).powi(2) + (a.y - b.y).powi(2)).sqrt() > 0.03)
        })
        .count();
    assert!(pushed >= 12, "{pushed} of 20 sequences pushed something");
}

#[test]
fn the_camera_shows_objects_and_the_arm_where_they_are() {
    // No noise: the pusher's pixel is dark (the pusher), a far table corner is wood.
    let c = SimConfig { noise: 0.0, length: 1, objects: [1, 1], ..config(Split::Train) };
    for seq in 0..20 {
        let f = &simulate(&c, 1, seq)[0];
        let px = |x: f32, y: f32| {
            let col = ((x + 0.5) * 64.0) as usize;
            let row = ((0.5 - y) * 64.0) as usize;
            let i = (row.min(63) * 64 + col.min(63)) * 3;
            [f.image[i], f.image[i + 1], f.image[i + 2]]
        };
        let p = px(f.state[0], f.state[1]);
        assert!(p.iter().all(|&v| v < 110), "pusher pixel {p:?}");
        let corner = px(-0.49, 0.49);
        assert!(corner[0] > 150 && corner[0] > corner[2], "table pixel {corner:?}");
    }
}
