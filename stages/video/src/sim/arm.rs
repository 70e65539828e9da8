//! The two-link arm that carries the pusher: a fixed base below the table's near edge, inverse
//! kinematics with one elbow branch (so the arm moves continuously), and the state vector.

use super::{ARM_BASE, ARM_LINKS};

/// The arm's joints for an end effector at `ee`: `(elbow position, yaw)` where yaw is the
/// direction of the forearm (rad). Targets out of reach are pulled onto the reachable annulus.
pub fn inverse_kinematics(ee: [f32; 2]) -> ([f32; 2], f32) {
    let [l1, l2] = ARM_LINKS;
    let (dx, dy) = (ee[0] - ARM_BASE[0], ee[1] - ARM_BASE[1]);
    let d = (dx * dx + dy * dy).sqrt().clamp((l1 - l2).abs() + 1e-4, l1 + l2 - 1e-4);
    let cos2 = ((d * d - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)).clamp(-1.0, 1.0);
    // The elbow bends to the right of the base-to-target line (q2 < 0).
    let q2 = -libm::acosf(cos2);
    let q1 = libm::atan2f(dy, dx) - libm::atan2f(l2 * libm::sinf(q2), l1 + l2 * libm::cosf(q2));
    let elbow = [ARM_BASE[0] + l1 * libm::cosf(q1), ARM_BASE[1] + l1 * libm::sinf(q1)];
    (elbow, q1 + q2)
}

/// The 5-number state of the spec: end-effector x, y, z, pitch (constant) and yaw.
pub fn state(ee: [f32; 2], z: f32) -> [f32; 5] {
    let (_, yaw) = inverse_kinematics(ee);
    [ee[0], ee[1], z, PITCH, yaw]
}

/// The pusher points straight down.
pub const PITCH: f32 = std::f32::consts::FRAC_PI_2;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn links_keep_their_lengths_and_reach_the_target() {
        for &ee in &[[0.0, 0.0], [0.3, 0.3], [-0.3, 0.3], [0.3, -0.3], [-0.3, -0.3], [0.1, -0.2]] {
            let (elbow, yaw) = inverse_kinematics(ee);
            let l1 = ((elbow[0] - ARM_BASE[0]).powi(2) + (elbow[1] - ARM_BASE[1]).powi(2)).sqrt();
            let l2 = ((ee[0] - elbow[0]).powi(2) + (ee[1] - elbow[1]).powi(2)).sqrt();
            assert!((l1 - ARM_LINKS[0]).abs() < 1e-4 && (l2 - ARM_LINKS[1]).abs() < 1e-4, "{ee:?}");
            let tip = [elbow[0] + ARM_LINKS[1] * yaw.cos(), elbow[1] + ARM_LINKS[1] * yaw.sin()];
            assert!((tip[0] - ee[0]).abs() < 1e-4 && (tip[1] - ee[1]).abs() < 1e-4, "{ee:?}");
        }
    }
}
