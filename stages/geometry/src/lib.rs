//! Geometry for the object side of the pipelines: the CSG prior, mesh loading and
//! voxelization, Lewiner marching cubes, Laplacian smoothing, connected components and
//! rendering. It stands on its own: no engine, no Arrow, no cache.

pub mod components;
pub mod csg;
pub mod export;
pub mod grid;
pub mod load;
pub mod marching_cubes;
pub mod mesh;
pub mod remesh;
pub mod render;
pub mod smoothing;
pub mod voxelize;

pub use grid::Grid;
pub use mesh::Mesh;
