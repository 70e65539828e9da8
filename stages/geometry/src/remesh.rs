//! The `remesh` recipe: marching cubes at a level with a padding layer, then Laplacian
//! smoothing. The same function serves the `remesh` stage and the quality functions that
//! remesh generator samples.

use crate::marching_cubes::marching_cubes;
use crate::smoothing::{laplacian_smooth, LaplacianParams};
use crate::{Grid, Mesh};

/// Parameters of [`remesh`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RemeshParams {
    /// Iso level (0.5 for occupancy and for generator densities in [0, 1]).
    pub level: f32,
    /// Layers of zeros around the grid so that surfaces close.
    pub pad: usize,
    pub smoothing: LaplacianParams,
}

impl Default for RemeshParams {
    fn default() -> Self {
        Self { level: 0.5, pad: 1, smoothing: LaplacianParams::default() }
    }
}

/// Marching cubes then smoothing. An empty grid gives an empty mesh.
pub fn remesh(grid: &Grid<f32>, p: &RemeshParams) -> Mesh {
    let mut mesh = marching_cubes(grid, p.level, p.pad);
    laplacian_smooth(&mut mesh, &p.smoothing);
    mesh
}
