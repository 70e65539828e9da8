//! The triangle mesh every geometry and grasp routine exchanges.

/// An indexed triangle mesh. Faces index into `vertices`; winding is outward (positive signed
/// volume) for meshes this crate produces.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    pub vertices: Vec<[f32; 3]>,
    pub faces: Vec<[u32; 3]>,
}

impl Mesh {
    pub fn is_empty(&self) -> bool {
        self.faces.is_empty()
    }
}
