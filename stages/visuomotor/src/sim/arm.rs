//! The arm of pick_sim: five revolute joints in the table's plane from push_sim's base below
//! the near edge, a lift channel and a parallel gripper. The policy's motor targets are its
//! seven joint values ([`Joints`]):
//!
//! | index | joint | unit | range |
//! |---|---|---|---|
//! | 0 | shoulder: angle of link 1 from the table's +x axis | rad | [−0.2, π + 0.2] |
//! | 1–4 | elbow and three wrist joints: angle of link k+1 relative to link k | rad | [−2.8, 2.8] |
//! | 5 | lift: height of the gripper above the table | m | [[`Z_MIN`], [`Z_MAX`]] |
//! | 6 | gripper opening: gap between the fingers | m | [0, [`GRIP_OPEN`]] |
//!
//! The end effector is the tip of link 5 with yaw ψ = q0 + … + q4 (the gripper's fingers sit
//! left and right of the last link and close across it, along ψ + π/2). Inverse kinematics
//! solves (x, y, ψ) for the five revolute joints by damped least squares, warm-started from the
//! current joints, with a weak pull toward a rest posture in the redundant directions.

use video::sim::ARM_BASE;

/// Link lengths (m), shoulder to gripper.
pub const LINKS: [f64; 5] = [0.42, 0.36, 0.22, 0.12, 0.06];
/// The lift channel's range (m).
pub const Z_MIN: f32 = 0.02;
pub const Z_MAX: f32 = 0.2;
/// The widest gripper opening (m).
pub const GRIP_OPEN: f32 = 0.13;
/// Joint limits of the revolute joints (rad).
pub const LIMITS: [[f32; 2]; 5] =
    [[-0.2, std::f32::consts::PI + 0.2], [-2.8, 2.8], [-2.8, 2.8], [-2.8, 2.8], [-2.8, 2.8]];
/// The rest posture the redundancy is pulled toward (rad).
pub const REST: [f64; 5] = [1.75, -0.35, -0.35, -0.3, -0.2];

/// The seven joint values (see the module's table).
pub type Joints = [f32; 7];

/// An end-effector pose: position (m), yaw (rad).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EePose {
    pub x: f32,
    pub y: f32,
    pub yaw: f32,
}

/// Positions of the base, the four inner joints and the end effector, and the yaw.
pub fn forward(q: &[f32]) -> ([[f32; 2]; 6], f32) {
    let q64: [f64; 5] = std::array::from_fn(|i| q[i] as f64);
    let (pts, yaw) = forward64(&q64);
    (pts.map(|p| [p[0] as f32, p[1] as f32]), yaw as f32)
}

/// The end-effector pose of joints `q` (the first five values are used).
pub fn end_effector(q: &[f32]) -> EePose {
    let (pts, yaw) = forward(q);
    EePose { x: pts[5][0], y: pts[5][1], yaw }
}

fn forward64(q: &[f64; 5]) -> ([[f64; 2]; 6], f64) {
    let mut pts = [[ARM_BASE[0] as f64, ARM_BASE[1] as f64]; 6];
    let mut a = 0.0;
    for i in 0..5 {
        a += q[i];
        pts[i + 1] = [pts[i][0] + LINKS[i] * libm::cos(a), pts[i][1] + LINKS[i] * libm::sin(a)];
    }
    (pts, a)
}

/// `a` wrapped into (−π, π].
pub fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = a - t * libm::floor(a / t + 0.5);
    if w <= -std::f64::consts::PI {
        w + t
    } else {
        w
    }
}

/// How many metres a radian of yaw error counts as in the least-squares problem.
const YAW_WEIGHT: f64 = 0.2;

/// The five revolute joints that put the end effector at `target`, from `start` (the current
/// joints): damped least squares, at most 200 iterations, stopping when the position is within
/// 10 µm and the yaw within 10 µrad. Targets out of reach end at the nearest reachable pose.
pub fn inverse(target: EePose, start: &[f32]) -> [f32; 5] {
    let mut q: [f64; 5] = std::array::from_fn(|i| start[i] as f64);
    let goal = [target.x as f64, target.y as f64, target.yaw as f64];
    let lambda2 = 1e-4;
    for it in 0..200 {
        let (pts, yaw) = forward64(&q);
        let ee = pts[5];
        let e = [goal[0] - ee[0], goal[1] - ee[1], YAW_WEIGHT * wrap(goal[2] - yaw)];
        if e[0].hypot(e[1]) < 1e-5 && e[2].abs() < 1e-5 * YAW_WEIGHT {
            break;
        }
        // Jacobian rows: x, y, weighted yaw; column i for joint i.
        let mut jac = [[0.0f64; 5]; 3];
        for i in 0..5 {
            jac[0][i] = -(ee[1] - pts[i][1]);
            jac[1][i] = ee[0] - pts[i][0];
            jac[2][i] = YAW_WEIGHT;
        }
        // A = J Jᵀ + λ² I; dq = Jᵀ A⁻¹ e, plus the rest-posture pull projected by I − J⁺J
        // (early iterations only, so that the last ones converge on the task alone).
        let mut a = [[0.0f64; 3]; 3];
        for r in 0..3 {
            for c in 0..3 {
                a[r][c] = (0..5).map(|i| jac[r][i] * jac[c][i]).sum::<f64>();
            }
            a[r][r] += lambda2;
        }
        let y = solve3(&a, e);
        let mut dq: [f64; 5] = std::array::from_fn(|i| (0..3).map(|r| jac[r][i] * y[r]).sum());
        if it < 20 {
            let pull: [f64; 5] = std::array::from_fn(|i| 0.05 * (REST[i] - q[i]));
            let jp = std::array::from_fn(|r| (0..5).map(|i| jac[r][i] * pull[i]).sum::<f64>());
            let yp = solve3(&a, jp);
            for i in 0..5 {
                dq[i] += pull[i] - (0..3).map(|r| jac[r][i] * yp[r]).sum::<f64>();
            }
        }
        // Steps of at most 0.3 rad keep the linearization honest.
        let big = dq.iter().fold(0.0f64, |m, d| m.max(d.abs()));
        let k = if big > 0.3 { 0.3 / big } else { 1.0 };
        for i in 0..5 {
            let [lo, hi] = LIMITS[i];
            q[i] = (q[i] + k * dq[i]).clamp(lo as f64, hi as f64);
        }
    }
    q.map(|v| v as f32)
}

/// Solves the symmetric positive definite 3×3 system `a x = b` (Cramer's rule).
fn solve3(a: &[[f64; 3]; 3], b: [f64; 3]) -> [f64; 3] {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    std::array::from_fn(|k| {
        let mut m = *a;
        for r in 0..3 {
            m[r][k] = b[r];
        }
        det(&m) / d
    })
}

/// The joints for an end-effector pose, a lift height and an opening, from `start`.
pub fn joints_for(pose: EePose, z: f32, opening: f32, start: &Joints) -> Joints {
    let q = inverse(pose, start);
    [q[0], q[1], q[2], q[3], q[4], z.clamp(Z_MIN, Z_MAX), opening.clamp(0.0, GRIP_OPEN)]
}

/// Joints clamped to their limits (a policy's output may leave them).
pub fn clamp(j: &Joints) -> Joints {
    let mut out = *j;
    for i in 0..5 {
        out[i] = if j[i].is_finite() { j[i].clamp(LIMITS[i][0], LIMITS[i][1]) } else { 0.0 };
    }
    out[5] = if j[5].is_finite() { j[5].clamp(Z_MIN, Z_MAX) } else { Z_MAX };
    out[6] = if j[6].is_finite() { j[6].clamp(0.0, GRIP_OPEN) } else { GRIP_OPEN };
    out
}

/// The rest posture as joints, lifted, gripper open.
pub fn rest() -> Joints {
    [REST[0] as f32, REST[1] as f32, REST[2] as f32, REST[3] as f32, REST[4] as f32, 0.1, GRIP_OPEN]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn inverse_kinematics_reaches_the_commanded_pose_within_a_millimetre() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut start = rest();
        let mut worst = (0.0f32, 0.0f32);
        for k in 0..400 {
            let target = EePose {
                x: rng.random_range(-0.4..0.4),
                y: rng.random_range(-0.42..0.4),
                yaw: rng.random_range(0.0..std::f32::consts::PI),
            };
            // Half from the rest posture, half warm-started from the previous solution.
            if k % 2 == 0 {
                start = rest();
            }
            let q = inverse(target, &start);
            let ee = end_effector(&q);
            let pos = (ee.x - target.x).hypot(ee.y - target.y);
            let yaw = wrap((ee.yaw - target.yaw) as f64).abs() as f32;
            worst = (worst.0.max(pos), worst.1.max(yaw));
            assert!(pos < 1e-3 && yaw < 1e-3, "{target:?}: {ee:?}");
            start[..5].copy_from_slice(&q);
        }
        assert!(worst.0 < 1e-4, "{worst:?}");
    }

    #[test]
    fn forward_kinematics_keeps_the_link_lengths() {
        let (pts, yaw) = forward(&[0.3, -0.5, 1.0, 0.2, -0.1]);
        for i in 0..5 {
            let l = (pts[i + 1][0] - pts[i][0]).hypot(pts[i + 1][1] - pts[i][1]);
            assert!((l as f64 - LINKS[i]).abs() < 1e-5);
        }
        assert!((yaw - 0.9).abs() < 1e-6);
        let x = 0.42 * 0.3f64.cos()
            + 0.36 * (-0.2f64).cos()
            + 0.22 * 0.8f64.cos()
            + 0.12 * 1.0f64.cos()
            + 0.06 * 0.9f64.cos();
        assert!((pts[5][0] as f64 - x).abs() < 1e-5);
    }
}
