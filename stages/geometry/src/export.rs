//! Meshes out to files that trimesh, MeshLab and Blender open: Wavefront OBJ and ASCII PLY
//! (written here, a few lines each) and binary STL (through stl_io, which computes nothing:
//! the facet normals are written from the triangles here).

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::Mesh;

/// A file format [`write_meshes`] writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Format {
    Obj,
    Ply,
    Stl,
}

impl Format {
    pub fn extension(self) -> &'static str {
        match self {
            Format::Obj => "obj",
            Format::Ply => "ply",
            Format::Stl => "stl",
        }
    }

    /// The format for an extension or name (`obj`, `ply`, `stl`, any case).
    pub fn parse(text: &str) -> Option<Self> {
        match text.to_ascii_lowercase().trim_start_matches('.') {
            "obj" => Some(Format::Obj),
            "ply" => Some(Format::Ply),
            "stl" => Some(Format::Stl),
            _ => None,
        }
    }
}

/// Why meshes could not be written.
#[derive(Debug, thiserror::Error)]
#[error("{}: cannot write: {source}", path.display())]
pub struct ExportError {
    pub path: PathBuf,
    pub source: std::io::Error,
}

/// Write one file per mesh into `dir` (created when missing), named `{name}.{ext}` when names
/// are given and `{id:06}.{ext}` otherwise. Returns the paths written, in input order.
pub fn write_meshes(
    dir: &Path,
    format: Format,
    meshes: &[(u32, Mesh)],
    names: Option<&[String]>,
) -> Result<Vec<PathBuf>, ExportError> {
    std::fs::create_dir_all(dir)
        .map_err(|source| ExportError { path: dir.to_path_buf(), source })?;
    let mut written = Vec::with_capacity(meshes.len());
    for (i, (id, mesh)) in meshes.iter().enumerate() {
        let stem = match names.and_then(|n| n.get(i)) {
            Some(name) => sanitize(name),
            None => format!("{id:06}"),
        };
        let path = dir.join(format!("{stem}.{}", format.extension()));
        let error = |source| ExportError { path: path.clone(), source };
        let file = std::fs::File::create(&path).map_err(error)?;
        let mut out = std::io::BufWriter::new(file);
        write_mesh(&mut out, format, mesh).map_err(error)?;
        out.flush().map_err(error)?;
        written.push(path);
    }
    Ok(written)
}

/// A file-name-safe version of `name`: path separators and control characters become `_`.
fn sanitize(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| if c == '/' || c == '\\' || c.is_control() { '_' } else { c })
        .collect();
    if s.is_empty() || s == "." || s == ".." {
        format!("_{s}")
    } else {
        s
    }
}

/// Write `mesh` in `format`.
pub fn write_mesh<W: Write>(out: &mut W, format: Format, mesh: &Mesh) -> std::io::Result<()> {
    match format {
        Format::Obj => write_obj(out, mesh),
        Format::Ply => write_ply(out, mesh),
        Format::Stl => write_stl(out, mesh),
    }
}

/// Wavefront OBJ: `v x y z` lines, then `f a b c` with 1-based indices.
pub fn write_obj<W: Write>(out: &mut W, mesh: &Mesh) -> std::io::Result<()> {
    writeln!(out, "# written by pipeline")?;
    for v in &mesh.vertices {
        writeln!(out, "v {} {} {}", v[0], v[1], v[2])?;
    }
    for f in &mesh.faces {
        writeln!(out, "f {} {} {}", f[0] + 1, f[1] + 1, f[2] + 1)?;
    }
    Ok(())
}

/// ASCII PLY with float vertices and `uchar`/`int` face lists.
pub fn write_ply<W: Write>(out: &mut W, mesh: &Mesh) -> std::io::Result<()> {
    writeln!(out, "ply\nformat ascii 1.0\ncomment written by pipeline")?;
    writeln!(out, "element vertex {}", mesh.vertices.len())?;
    writeln!(out, "property float x\nproperty float y\nproperty float z")?;
    writeln!(out, "element face {}", mesh.faces.len())?;
    writeln!(out, "property list uchar int vertex_indices\nend_header")?;
    for v in &mesh.vertices {
        writeln!(out, "{} {} {}", v[0], v[1], v[2])?;
    }
    for f in &mesh.faces {
        writeln!(out, "3 {} {} {}", f[0], f[1], f[2])?;
    }
    Ok(())
}

/// Binary STL. Faces that index past the vertices are an `InvalidInput` error.
pub fn write_stl<W: Write>(out: &mut W, mesh: &Mesh) -> std::io::Result<()> {
    let mut triangles = Vec::with_capacity(mesh.faces.len());
    for (i, f) in mesh.faces.iter().enumerate() {
        let corner = |k: u32| {
            mesh.vertices.get(k as usize).copied().ok_or_else(|| {
                std::io::Error::new(
                    std::io::ErrorKind::InvalidInput,
                    format!("face {i} indexes past the vertices"),
                )
            })
        };
        let p = [corner(f[0])?, corner(f[1])?, corner(f[2])?];
        let e1: [f32; 3] = std::array::from_fn(|k| p[1][k] - p[0][k]);
        let e2: [f32; 3] = std::array::from_fn(|k| p[2][k] - p[0][k]);
        let n = [
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        ];
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        let normal = if len > 0.0 { n.map(|c| c / len) } else { [0.0; 3] };
        triangles.push(stl_io::Triangle {
            normal: stl_io::Normal::new(normal),
            vertices: p.map(stl_io::Vertex::new),
        });
    }
    stl_io::write_stl(out, triangles.iter())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::load::load_mesh;

    fn tetrahedron() -> Mesh {
        Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.25]],
            faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        }
    }

    #[test]
    fn every_format_reads_back_through_the_loader() {
        let dir = tempfile::tempdir().unwrap();
        let meshes = vec![(3, tetrahedron()), (12, tetrahedron())];
        for format in [Format::Obj, Format::Ply, Format::Stl] {
            let paths = write_meshes(dir.path(), format, &meshes, None).unwrap();
            assert_eq!(
                paths[1].file_name().unwrap().to_string_lossy(),
                format!("000012.{}", format.extension())
            );
            let back = load_mesh(&paths[0]).unwrap();
            if format == Format::Stl {
                // STL stores triangle soups; the reader merges equal corners again.
                assert_eq!(back.vertices.len(), 4);
                assert_eq!(back.faces.len(), 4);
            } else if format == Format::Obj {
                // The OBJ reader renumbers vertices in first-use order: compare the triangles.
                let corners = |m: &Mesh| -> Vec<[[f32; 3]; 3]> {
                    m.faces.iter().map(|f| f.map(|i| m.vertices[i as usize])).collect()
                };
                assert_eq!(corners(&back), corners(&meshes[0].1));
            } else {
                assert_eq!(back, meshes[0].1, "{format:?}");
            }
        }
    }

    #[test]
    fn names_become_safe_file_names() {
        let dir = tempfile::tempdir().unwrap();
        let names = vec!["cup/v2".to_string()];
        let paths =
            write_meshes(dir.path(), Format::Obj, &[(0, tetrahedron())], Some(&names)).unwrap();
        assert_eq!(paths[0], dir.path().join("cup_v2.obj"));
        assert_eq!(Format::parse(".STL"), Some(Format::Stl));
        assert_eq!(Format::parse("off"), None);
    }

    #[test]
    fn stl_normals_point_along_the_winding() {
        let mut bytes = Vec::new();
        write_stl(&mut bytes, &tetrahedron()).unwrap();
        // Face 0 is (0, 2, 1) in the z = 0 plane: its normal is −z.
        let normal: Vec<f32> = (0..3)
            .map(|k| f32::from_le_bytes(bytes[84 + 4 * k..88 + 4 * k].try_into().unwrap()))
            .collect();
        assert_eq!(normal, vec![0.0, 0.0, -1.0]);
        let bad = Mesh { vertices: vec![[0.0; 3]], faces: vec![[0, 0, 5]] };
        assert!(write_stl(&mut Vec::new(), &bad).is_err());
    }
}
