//! The geometry and grasping family of stage kinds: objects in (`csg_prior`, `load_meshes`,
//! `thin_objects`), their conversions (`voxelize`, `remesh`) and views (`render`), and the
//! measurements on them (`components`, `grasp_quality`, `ferrari_canny`). Thin adapters around
//! the `geometry` and `grasp` crates.

pub mod components;
pub mod csg_prior;
pub mod ferrari_canny;
pub mod grasp_quality;
pub mod load_meshes;
pub mod remesh;
pub mod render;
pub mod thin_objects;
pub mod voxelize;
