//! Dex-Net's mean robust Ferrari–Canny grasp quality (`specs/grasp-quality.md`): an antipodal
//! rejection sampler for parallel-jaw grasps on a mesh, the Ferrari–Canny ε of a grasp with
//! soft-finger contacts (an own 6-D convex hull), and its Monte-Carlo expectation under
//! perturbations of gripper pose, object pose and friction.
//!
//! Everything is deterministic in (parameters, mesh, seed, object id): all randomness of an
//! object comes from [`object_rng`], so scores never depend on thread count or order.

pub mod hull;
pub mod metric;
pub mod object;
pub mod params;
pub mod robust;
pub mod sampler;
pub mod shapes;

pub use metric::{ferrari_canny, ferrari_canny_with_forces, grasp_epsilon, Contact};
pub use object::Object;
pub use params::{ContactModel, GraspParams, InvalidParam};
pub use robust::{evaluate_object, object_rng, GraspRecord, ObjectQuality};
pub use sampler::{sample_grasps, Grasp};
