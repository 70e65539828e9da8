//! Object preparation: checks a mesh, centers it at its bounding-box center, scales it so that
//! its smallest bounding-box side is `object_min_side`, and builds what the sampler and the
//! metric query: a parry3d `TriMesh` (its BVH answers ray casts), area-weighted vertex normals
//! and an area table for uniform surface sampling.

use geometry::Mesh;
use nalgebra::{Point3, Vector3};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{FeatureId, TriMesh};
use rand::Rng;

/// A surface point with its outward unit normal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    pub point: Vector3<f64>,
    pub outward_normal: Vector3<f64>,
}

/// A mesh ready for grasping, in metres, centered at its bounding-box center (the center of
/// mass used by the metric is the origin).
pub struct Object {
    trimesh: TriMesh,
    vertices: Vec<Vector3<f64>>,
    faces: Vec<[u32; 3]>,
    vertex_normals: Vec<Vector3<f64>>,
    /// Running sum of face areas, for sampling by area.
    cumulative_area: Vec<f64>,
    /// Input coordinates = `center + point / scale`.
    center: Vector3<f64>,
    scale: f64,
}

impl Object {
    /// Prepare `mesh` (any units), or say why it cannot be graspable.
    pub fn new(mesh: &Mesh, object_min_side: f64) -> Result<Self, String> {
        if mesh.faces.is_empty() || mesh.vertices.is_empty() {
            return Err("empty mesh".into());
        }
        if mesh.vertices.iter().flatten().any(|x| !x.is_finite()) {
            return Err("non-finite vertex coordinates".into());
        }
        let nv = mesh.vertices.len();
        if let Some(f) = mesh.faces.iter().position(|f| f.iter().any(|&i| i as usize >= nv)) {
            return Err(format!("face {f} indexes a vertex out of range ({nv} vertices)"));
        }
        let proper: Vec<[u32; 3]> = mesh
            .faces
            .iter()
            .copied()
            .filter(|f| f[0] != f[1] && f[1] != f[2] && f[0] != f[2])
            .collect();
        let boundary = boundary_edges(&mesh.vertices, &proper);
        if boundary > 0 {
            return Err(format!("open mesh ({boundary} boundary edges)"));
        }
        let (lo, hi) = bounds(&mesh.vertices);
        let sides = hi - lo;
        let min_side = sides.min();
        if min_side.is_nan() || min_side <= 1e-9 * sides.max() {
            return Err("flat mesh (a bounding-box side is zero)".into());
        }
        let center = (lo + hi) / 2.0;
        let scale = object_min_side / min_side;
        let vertices: Vec<Vector3<f64>> = mesh
            .vertices
            .iter()
            .map(|v| (Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64) - center) * scale)
            .collect();
        let area_floor = 1e-14 * object_min_side * object_min_side;
        let mut faces = Vec::with_capacity(proper.len());
        let mut volume6 = 0.0;
        for f in proper {
            let [a, b, c] = f.map(|i| vertices[i as usize]);
            if (b - a).cross(&(c - a)).norm() > area_floor {
                faces.push(f);
                volume6 += a.dot(&b.cross(&c));
            }
        }
        if faces.is_empty() {
            return Err("every triangle is degenerate".into());
        }
        let scale3 = object_min_side.powi(3);
        if volume6.abs() < 1e-9 * scale3 {
            return Err("the mesh encloses no volume".into());
        }
        if volume6 < 0.0 {
            for f in &mut faces {
                f.swap(1, 2);
            }
        }
        let mut vertex_normals = vec![Vector3::zeros(); vertices.len()];
        let mut cumulative_area = Vec::with_capacity(faces.len());
        let mut total = 0.0;
        for f in &faces {
            let [a, b, c] = f.map(|i| vertices[i as usize]);
            let n = (b - a).cross(&(c - a));
            for &i in f {
                vertex_normals[i as usize] += n;
            }
            total += n.norm() / 2.0;
            cumulative_area.push(total);
        }
        for n in &mut vertex_normals {
            let len = n.norm();
            if len > 0.0 {
                *n /= len;
            }
        }
        let points: Vec<Point3<f32>> =
            vertices.iter().map(|v| Point3::new(v.x as f32, v.y as f32, v.z as f32)).collect();
        let trimesh = TriMesh::new(points, faces.clone())
            .map_err(|e| format!("cannot index the mesh: {e}"))?;
        Ok(Self { trimesh, vertices, faces, vertex_normals, cumulative_area, center, scale })
    }

    /// Map a point of the prepared (metre, centered) frame back to the input mesh's frame.
    pub fn to_input_frame(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.center + p / self.scale
    }

    /// Map a point of the input mesh's frame into the prepared frame.
    pub fn to_object_frame(&self, p: &Vector3<f64>) -> Vector3<f64> {
        (p - self.center) * self.scale
    }

    /// Metres per input unit.
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// A point drawn uniformly by area, with its interpolated outward normal.
    pub fn sample_surface(&self, rng: &mut impl Rng) -> SurfacePoint {
        let total = *self.cumulative_area.last().unwrap_or(&0.0);
        let target = rng.random::<f64>() * total;
        let face = self.cumulative_area.partition_point(|&a| a <= target).min(self.faces.len() - 1);
        let (u, v): (f64, f64) = (rng.random(), rng.random());
        let su = u.sqrt();
        let bary = [1.0 - su, su * (1.0 - v), su * v];
        let [a, b, c] = self.faces[face].map(|i| self.vertices[i as usize]);
        let point = a * bary[0] + b * bary[1] + c * bary[2];
        SurfacePoint { point, outward_normal: self.normal_at(face, bary) }
    }

    /// The first surface crossing from `origin` along the unit `direction` within `max_dist`.
    pub fn first_hit(
        &self,
        origin: &Vector3<f64>,
        direction: &Vector3<f64>,
        max_dist: f64,
    ) -> Option<SurfacePoint> {
        let ray = Ray::new(
            Point3::new(origin.x as f32, origin.y as f32, origin.z as f32),
            nalgebra::Vector3::new(direction.x as f32, direction.y as f32, direction.z as f32),
        );
        let hit = self.trimesh.cast_local_ray_and_get_normal(&ray, max_dist as f32, false)?;
        let FeatureId::Face(id) = hit.feature else {
            return None;
        };
        let face = id as usize % self.faces.len();
        let point = origin + direction * hit.time_of_impact as f64;
        let bary = self.barycentric(face, &point);
        Some(SurfacePoint { point, outward_normal: self.normal_at(face, bary) })
    }

    /// Whether any surface lies within `max_dist` of `origin` along `direction`.
    pub fn hits(&self, origin: &Vector3<f64>, direction: &Vector3<f64>, max_dist: f64) -> bool {
        let ray = Ray::new(
            Point3::new(origin.x as f32, origin.y as f32, origin.z as f32),
            nalgebra::Vector3::new(direction.x as f32, direction.y as f32, direction.z as f32),
        );
        self.trimesh.cast_local_ray(&ray, max_dist as f32, false).is_some()
    }

    fn barycentric(&self, face: usize, p: &Vector3<f64>) -> [f64; 3] {
        let [a, b, c] = self.faces[face].map(|i| self.vertices[i as usize]);
        let (e0, e1, ep) = (b - a, c - a, p - a);
        let (d00, d01, d11) = (e0.dot(&e0), e0.dot(&e1), e1.dot(&e1));
        let (d20, d21) = (ep.dot(&e0), ep.dot(&e1));
        let denom = d00 * d11 - d01 * d01;
        if denom.is_nan() || denom <= 0.0 {
            return [1.0 / 3.0; 3];
        }
        let v = ((d11 * d20 - d01 * d21) / denom).clamp(0.0, 1.0);
        let w = ((d00 * d21 - d01 * d20) / denom).clamp(0.0, 1.0 - v);
        [1.0 - v - w, v, w]
    }

    /// The interpolated vertex normal, or the face normal where interpolation degenerates or
    /// points inward.
    fn normal_at(&self, face: usize, bary: [f64; 3]) -> Vector3<f64> {
        let f = self.faces[face];
        let [a, b, c] = f.map(|i| self.vertices[i as usize]);
        let face_normal = (b - a).cross(&(c - a)).normalize();
        let n: Vector3<f64> =
            (0..3).map(|k| self.vertex_normals[f[k] as usize] * bary[k]).sum::<Vector3<f64>>();
        let len = n.norm();
        if len > 1e-6 && n.dot(&face_normal) > 0.0 {
            n / len
        } else {
            face_normal
        }
    }
}

fn bounds(vertices: &[[f32; 3]]) -> (Vector3<f64>, Vector3<f64>) {
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for v in vertices {
        for k in 0..3 {
            lo[k] = lo[k].min(v[k] as f64);
            hi[k] = hi[k].max(v[k] as f64);
        }
    }
    (lo, hi)
}

/// Undirected edges used by exactly one face, after welding vertices at identical positions.
fn boundary_edges(vertices: &[[f32; 3]], faces: &[[u32; 3]]) -> usize {
    let mut first_at = std::collections::HashMap::with_capacity(vertices.len());
    let weld: Vec<u32> = vertices
        .iter()
        .enumerate()
        .map(|(i, v)| *first_at.entry(v.map(f32::to_bits)).or_insert(i as u32))
        .collect();
    let mut edges: Vec<(u32, u32)> = Vec::with_capacity(faces.len() * 3);
    for f in faces {
        let w = f.map(|i| weld[i as usize]);
        for k in 0..3 {
            let (a, b) = (w[k], w[(k + 1) % 3]);
            if a != b {
                edges.push((a.min(b), a.max(b)));
            }
        }
    }
    edges.sort_unstable();
    let mut boundary = 0;
    let mut i = 0;
    while i < edges.len() {
        let mut j = i + 1;
        while j < edges.len() && edges[j] == edges[i] {
            j += 1;
        }
        if j - i == 1 {
            boundary += 1;
        }
        i = j;
    }
    boundary
}
