//! Cubic voxel grids. Voxel (x, y, z) sits at index `x + n·(y + n·z)`: x is fastest in memory,
//! voxel centers are at integer coordinates.

/// A cubic grid of resolution `n` holding one value per voxel: `bool` for occupancy, `f32` for
/// generator densities.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid<T> {
    n: usize,
    data: Vec<T>,
}

impl<T: Clone + Default> Grid<T> {
    /// A grid of resolution `n` filled with the default value (empty / zero).
    pub fn new(n: usize) -> Self {
        Self { n, data: vec![T::default(); n * n * n] }
    }
}

impl<T> Grid<T> {
    /// Wrap `data` of length `n³`. Returns `None` when the length does not match.
    pub fn from_vec(n: usize, data: Vec<T>) -> Option<Self> {
        (data.len() == n * n * n).then_some(Self { n, data })
    }

    pub fn resolution(&self) -> usize {
        self.n
    }

    #[inline]
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        x + self.n * (y + self.n * z)
    }

    #[inline]
    pub fn get(&self, x: usize, y: usize, z: usize) -> &T {
        &self.data[self.index(x, y, z)]
    }

    #[inline]
    pub fn set(&mut self, x: usize, y: usize, z: usize, value: T) {
        let i = self.index(x, y, z);
        self.data[i] = value;
    }

    pub fn as_slice(&self) -> &[T] {
        &self.data
    }

    pub fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.data
    }

    pub fn into_vec(self) -> Vec<T> {
        self.data
    }
}
