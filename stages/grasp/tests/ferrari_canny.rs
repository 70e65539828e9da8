//! The Ferrari–Canny ε against the spec's table, its closed form, and Qhull as an independent
//! hull oracle.

use grasp::hull::{origin_depth, Hull};
use grasp::metric::{grasp_epsilon, wrenches, Contact};
use grasp::{ferrari_canny, ferrari_canny_with_forces, ContactModel};
use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn model(friction: f64, soft_fingers: bool, torque_scaling: f64) -> ContactModel {
    ContactModel { friction, cone_edges: 8, soft_fingers, finger_radius: 0.005, torque_scaling }
}

fn check(actual: f64, expected: f64, rel: f64, what: &str) {
    let err = if expected == 0.0 { actual.abs() } else { ((actual - expected) / expected).abs() };
    assert!(err <= rel, "{what}: got {actual:e}, expected {expected:e} (relative error {err:e})");
}

/// Two antipodal contacts at ±a along `axis` around `com`, inward normals toward each other.
fn antipodal(
    a: f64,
    axis: Vector3<f64>,
    offset: Vector3<f64>,
) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
    (vec![offset - a * axis, offset + a * axis], vec![axis, -axis])
}

fn closed_form(a: f64, mu: f64, s: f64, r: f64, m: u32) -> f64 {
    let c = (std::f64::consts::PI / m as f64).cos();
    let sum = 1.0
        + (c * mu).powi(-2)
        + (c * s * a * mu).powi(-2)
        + (s * std::f64::consts::PI * r * r * mu).powi(-2);
    sum.powf(-0.5)
}

#[test]
fn spec_table_two_contacts() {
    let com = Vector3::zeros();
    let (c, n) = antipodal(0.02, Vector3::z(), Vector3::zeros());
    let cases = [
        (0.5, 50.0, 1.963456e-3),
        (0.5, 1000.0, 3.909850e-2),
        (0.5, 1.0, 3.926955e-5),
        (1.0, 50.0, 3.926890e-3),
    ];
    for (mu, s, expected) in cases {
        let eps = ferrari_canny(&c, &n, &com, &model(mu, true, s));
        check(eps, expected, 1e-6, &format!("μ {mu}, s {s}"));
    }
    // Opposite box faces: the same contacts, closed by the jaws along the axis.
    let jaws = [
        Contact { point: c[0], inward_normal: n[0], in_direction: Vector3::z() },
        Contact { point: c[1], inward_normal: n[1], in_direction: -Vector3::z() },
    ];
    check(grasp_epsilon(&jaws, &com, &model(0.5, true, 50.0)), 1.963456e-3, 1e-6, "jaws");
    assert_eq!(ferrari_canny(&c, &n, &com, &model(0.5, false, 50.0)), 0.0, "hard fingers");
    assert_eq!(ferrari_canny(&c, &n, &com, &model(0.0, true, 50.0)), 0.0, "μ = 0");
    assert_eq!(grasp_epsilon(&jaws, &com, &model(0.0, true, 50.0)), 0.0, "μ = 0 jaws");
}

#[test]
fn spec_table_off_center_and_tilted() {
    let com = Vector3::zeros();
    let (c, n) = antipodal(0.02, Vector3::z(), Vector3::new(0.005, 0.0, 0.0));
    let eps = ferrari_canny(&c, &n, &com, &model(0.5, true, 50.0));
    check(eps, 1.903075e-3, 1e-6, "axis 5 mm off the COM");
    let (c, n) = antipodal(0.02, Vector3::z(), Vector3::new(0.0, 0.005, 0.0));
    let eps = ferrari_canny(&c, &n, &com, &model(0.5, true, 50.0));
    check(eps, 1.903075e-3, 1e-6, "axis 5 mm off the COM along y");

    // Normals tilted 30° (beyond atan 0.5 ≈ 26.6°), both by the jaws' slip test and by the
    // hull alone (the line between the contacts leaves both friction cones).
    let (c, _) = antipodal(0.02, Vector3::z(), Vector3::zeros());
    let tilt = Rotation3::from_axis_angle(&Vector3::x_axis(), 30f64.to_radians());
    let n = vec![tilt * Vector3::z(), tilt * -Vector3::z()];
    let jaws = [
        Contact { point: c[0], inward_normal: n[0], in_direction: Vector3::z() },
        Contact { point: c[1], inward_normal: n[1], in_direction: -Vector3::z() },
    ];
    assert_eq!(grasp_epsilon(&jaws, &com, &model(0.5, true, 50.0)), 0.0);
    assert_eq!(ferrari_canny(&c, &n, &com, &model(0.5, true, 50.0)), 0.0);
    // A 20° tilt stays inside the cone and keeps a positive ε.
    let tilt = Rotation3::from_axis_angle(&Vector3::x_axis(), 20f64.to_radians());
    let n = vec![tilt * Vector3::z(), tilt * -Vector3::z()];
    assert!(ferrari_canny(&c, &n, &com, &model(0.5, true, 50.0)) > 1e-4);
}

#[test]
fn spec_table_three_and_four_hard_contacts() {
    let a = 0.02;
    let com = Vector3::zeros();
    let dirs: Vec<Vector3<f64>> = (0..3)
        .map(|k| {
            let t = 2.0 * std::f64::consts::PI * k as f64 / 3.0;
            Vector3::new(t.cos(), t.sin(), 0.0)
        })
        .collect();
    let contacts: Vec<_> = dirs.iter().map(|d| a * d).collect();
    let normals: Vec<_> = dirs.iter().map(|d| -d).collect();
    let eps = ferrari_canny(&contacts, &normals, &com, &model(0.5, false, 50.0));
    check(eps, 0.2759252, 1e-6, "three contacts");

    let s3 = 1.0 / 3f64.sqrt();
    let dirs = [
        Vector3::new(s3, s3, s3),
        Vector3::new(s3, -s3, -s3),
        Vector3::new(-s3, s3, -s3),
        Vector3::new(-s3, -s3, s3),
    ];
    let contacts: Vec<_> = dirs.iter().map(|d| a * d).collect();
    let normals: Vec<_> = dirs.iter().map(|d| -d).collect();
    let eps = ferrari_canny(&contacts, &normals, &com, &model(0.5, false, 50.0));
    check(eps, 0.3430275, 1e-6, "four contacts");
}

#[test]
fn closed_form_on_random_draws() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for draw in 0..200 {
        let a = rng.random_range(0.005..0.05);
        let mu = rng.random_range(0.1..1.5);
        let s = 10f64.powf(rng.random_range(0.0..3.5));
        let r = rng.random_range(0.001..0.01);
        let m = 2 * rng.random_range(2..9u32);
        let axis = random_unit(&mut rng);
        let com = Vector3::new(rng.random(), rng.random(), rng.random()) * 0.1;
        let (c, n) = antipodal(a, axis, com);
        let model = ContactModel {
            friction: mu,
            cone_edges: m,
            soft_fingers: true,
            finger_radius: r,
            torque_scaling: s,
        };
        let eps = ferrari_canny(&c, &n, &com, &model);
        check(
            eps,
            closed_form(a, mu, s, r, m),
            1e-9,
            &format!("draw {draw}: a {a}, μ {mu}, s {s}, r {r}, m {m}"),
        );
    }
}

#[test]
fn normal_force_scales_epsilon() {
    let com = Vector3::zeros();
    let (c, n) = antipodal(0.02, Vector3::z(), Vector3::zeros());
    let m = model(0.5, true, 50.0);
    let unit = ferrari_canny(&c, &n, &com, &m);
    let half = ferrari_canny_with_forces(&c, &n, &[0.5, 0.5], &com, &m);
    check(half, unit / 2.0, 1e-12, "both forces halved");
    assert_eq!(ferrari_canny_with_forces(&c, &n, &[1.0, 0.0], &com, &m), 0.0);
    // Bad input gives 0, never a panic.
    assert_eq!(ferrari_canny(&c, &n[..1], &com, &m), 0.0);
    assert_eq!(ferrari_canny(&c, &[n[0], Vector3::zeros()], &com, &m), 0.0);
    assert_eq!(ferrari_canny(&c, &n, &Vector3::new(f64::NAN, 0.0, 0.0), &m), 0.0);
}

fn random_unit(rng: &mut impl Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let n = v.norm();
        if n > 0.1 && n <= 1.0 {
            return v / n;
        }
    }
}

/// ε by Qhull: `None` when Qhull refuses the input (it spans fewer than 6 dimensions).
fn qhull_depth(points: &[[f64; 6]]) -> Option<f64> {
    let qh =
        qhull_enhanced::Qh::builder().compute(true).build_from_iter(points.iter().copied()).ok()?;
    let depth = qh.facets().map(|f| -f.offset()).fold(f64::INFINITY, f64::min);
    Some(depth)
}

/// A random 2–4 contact wrench set: contacts near a sphere, inward normals tilted randomly
/// from the center direction, random contact model.
fn random_set(rng: &mut impl Rng) -> Vec<[f64; 6]> {
    let k = rng.random_range(2..=4usize);
    let mut contacts = Vec::new();
    let mut normals = Vec::new();
    let first = random_unit(rng);
    for i in 0..k {
        // Two-contact sets are near-antipodal, so that about half are in force closure.
        let d = if k == 2 && i == 1 {
            -first
        } else if i == 0 {
            first
        } else {
            random_unit(rng)
        };
        let radius = rng.random_range(0.01..0.04);
        let tilt = Rotation3::new(random_unit(rng) * rng.random_range(0.0..0.7));
        contacts.push(d * radius + Vector3::new(rng.random(), rng.random(), rng.random()) * 0.003);
        normals.push(tilt * -d);
    }
    let forces: Vec<f64> = (0..k).map(|_| rng.random_range(0.3..1.0)).collect();
    let model = ContactModel {
        friction: rng.random_range(0.2..1.2),
        cone_edges: rng.random_range(4..=10),
        soft_fingers: k == 2 || rng.random::<bool>(),
        finger_radius: rng.random_range(0.002..0.01),
        torque_scaling: 10f64.powf(rng.random_range(1.0..3.0)),
    };
    wrenches(&contacts, &normals, &forces, &Vector3::zeros(), &model).unwrap()
}

#[test]
fn agrees_with_qhull_on_random_wrench_sets() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (mut closed, mut open) = (0, 0);
    for set in 0..1200 {
        let points = random_set(&mut rng);
        let ours = Hull::new(&points).expect("full-rank random set");
        let tol = ours.tolerance();
        let eps = ours.origin_depth();
        let oracle = qhull_depth(&points).expect("qhull hull");
        let oracle_closed = oracle > tol;
        assert_eq!(eps > 0.0, oracle_closed, "set {set}: ours {eps:e}, qhull {oracle:e}");
        if oracle_closed {
            closed += 1;
            check(eps, oracle, 1e-8, &format!("set {set}"));
        } else {
            open += 1;
        }
    }
    // Both decisions are exercised.
    assert!(closed > 200 && open > 200, "closed {closed}, open {open}");
}

#[test]
fn rank_deficient_sets_score_zero() {
    // Hard fingers on two antipodal contacts: no torque about the axis, rank 5.
    let (c, n) = antipodal(0.02, Vector3::z(), Vector3::zeros());
    let w = wrenches(&c, &n, &[1.0, 1.0], &Vector3::zeros(), &model(0.5, false, 50.0)).unwrap();
    assert!(Hull::new(&w).is_err());
    assert_eq!(origin_depth(&w), 0.0);
}
