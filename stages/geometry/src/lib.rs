//! Geometry for the object side of the pipelines: the CSG prior, mesh loading and
//! voxelization, Lewiner marching cubes, Laplacian smoothing, connected components and
//! rendering. It stands on its own: no engine, no Arrow, no cache.

pub mod grid;
pub mod mesh;

pub use grid::Grid;
pub use mesh::Mesh;
