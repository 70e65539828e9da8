//! Mesh files in, [`Mesh`] out: OBJ (tobj), STL ASCII and binary (stl_io), PLY (ply-rs) and
//! OFF (a small parser here, no maintained crate reads it), with one error per bad file that
//! names the file and the problem.
//!
//! Every loaded mesh is checked: at least one face, finite coordinates, face indices in range.
//! Polygons are split into triangle fans. OBJ files keep their position indices (texture seams do
//! not split vertices), all groups of a file are merged into one mesh, and vertices come in
//! first-use order (tobj's); unreferenced vertices are dropped.

use std::io::{BufRead, BufReader, Cursor};
use std::path::{Path, PathBuf};

use crate::Mesh;

/// The file extensions [`load_mesh`] reads (compared case-insensitively).
pub const EXTENSIONS: &[&str] = &["obj", "stl", "ply", "off"];

/// Why a mesh file, folder or glob could not be read.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{}: no such file or folder", path.display())]
    Missing { path: PathBuf },
    #[error("{}: cannot read: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("invalid glob `{pattern}`: {message}")]
    Pattern { pattern: String, message: String },
    #[error("{}: no mesh files (looked for {})", path.display(), EXTENSIONS.join(", "))]
    NoFiles { path: PathBuf },
    #[error("{}: unsupported extension (expected one of {})", path.display(), EXTENSIONS.join(", "))]
    Extension { path: PathBuf },
    #[error("{}: cannot parse: {message}", path.display())]
    Parse { path: PathBuf, message: String },
    #[error("{}: {problem}", path.display())]
    Invalid { path: PathBuf, problem: MeshProblem },
}

/// What is wrong with a parsed mesh.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum MeshProblem {
    #[error("no faces")]
    NoFaces,
    #[error("vertex {index} has a coordinate that is not finite")]
    NotFinite { index: usize },
    #[error("face {face} indexes vertex {index} but there are {count} vertices")]
    IndexOutOfRange { face: usize, index: u64, count: usize },
}

/// Check a mesh for the problems [`MeshProblem`] names.
pub fn check(mesh: &Mesh) -> Result<(), MeshProblem> {
    if mesh.faces.is_empty() {
        return Err(MeshProblem::NoFaces);
    }
    if let Some(index) = mesh.vertices.iter().position(|v| v.iter().any(|c| !c.is_finite())) {
        return Err(MeshProblem::NotFinite { index });
    }
    let count = mesh.vertices.len();
    for (face, f) in mesh.faces.iter().enumerate() {
        if let Some(&index) = f.iter().find(|&&i| i as usize >= count) {
            return Err(MeshProblem::IndexOutOfRange { face, index: index as u64, count });
        }
    }
    Ok(())
}

/// The mesh files that `pattern` names, sorted by file name (then by full path): a folder (its
/// files with a supported extension, not recursive), a glob (`meshes/*.obj`) or one file.
pub fn find_files(pattern: &Path) -> Result<Vec<PathBuf>, LoadError> {
    let text = pattern.to_string_lossy();
    let mut files: Vec<PathBuf> = if pattern.is_dir() {
        let entries = std::fs::read_dir(pattern)
            .map_err(|source| LoadError::Io { path: pattern.to_path_buf(), source })?;
        let mut files = Vec::new();
        for entry in entries {
            let entry =
                entry.map_err(|source| LoadError::Io { path: pattern.to_path_buf(), source })?;
            let path = entry.path();
            if path.is_file() && supported(&path) {
                files.push(path);
            }
        }
        files
    } else if text.contains(['*', '?', '[']) {
        let paths = glob::glob(&text).map_err(|e| LoadError::Pattern {
            pattern: text.to_string(),
            message: e.to_string(),
        })?;
        let mut files = Vec::new();
        for path in paths {
            let path = path.map_err(|e| LoadError::Io {
                path: e.path().to_path_buf(),
                source: std::io::Error::new(e.error().kind(), e.error().to_string()),
            })?;
            if path.is_file() {
                files.push(path);
            }
        }
        files
    } else if pattern.is_file() {
        vec![pattern.to_path_buf()]
    } else {
        return Err(LoadError::Missing { path: pattern.to_path_buf() });
    };
    if files.is_empty() {
        return Err(LoadError::NoFiles { path: pattern.to_path_buf() });
    }
    files.sort_by(|a, b| a.file_name().cmp(&b.file_name()).then_with(|| a.cmp(b)));
    Ok(files)
}

fn supported(path: &Path) -> bool {
    extension(path).is_some_and(|e| EXTENSIONS.contains(&e.as_str()))
}

fn extension(path: &Path) -> Option<String> {
    path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase())
}

/// Read and check one mesh file; the format comes from the extension.
pub fn load_mesh(path: &Path) -> Result<Mesh, LoadError> {
    let bytes = read(path)?;
    parse_mesh(path, &bytes)
}

/// Parse and check mesh bytes; `path` gives the format (its extension) and names the file in errors.
pub fn parse_mesh(path: &Path, bytes: &[u8]) -> Result<Mesh, LoadError> {
    let parse = |message: String| LoadError::Parse { path: path.to_path_buf(), message };
    let mesh = match extension(path).as_deref() {
        Some("obj") => parse_obj(bytes).map_err(parse)?,
        Some("stl") => parse_stl(bytes).map_err(parse)?,
        Some("ply") => parse_ply(bytes).map_err(parse)?,
        Some("off") => parse_off(bytes).map_err(parse)?,
        _ => return Err(LoadError::Extension { path: path.to_path_buf() }),
    };
    check(&mesh).map_err(|problem| LoadError::Invalid { path: path.to_path_buf(), problem })?;
    Ok(mesh)
}

/// The file's bytes, with an error that names it.
pub fn read(path: &Path) -> Result<Vec<u8>, LoadError> {
    std::fs::read(path).map_err(|source| match source.kind() {
        std::io::ErrorKind::NotFound => LoadError::Missing { path: path.to_path_buf() },
        _ => LoadError::Io { path: path.to_path_buf(), source },
    })
}

/// A blake3 digest over the names of `files` relative to `base` and the blake3 digests of
/// their contents, for keying a stage on what it read: the same files in another folder (data
/// moved, or on another machine) give the same digest. A file outside `base` counts by its file
/// name.
pub fn fingerprint(base: &Path, files: &[PathBuf]) -> Result<String, LoadError> {
    let mut hasher = blake3::Hasher::new();
    for path in files {
        let bytes = read(path)?;
        let name = relative_name(base, path);
        hasher.update(&(name.len() as u64).to_le_bytes());
        hasher.update(name.as_bytes());
        hasher.update(blake3::hash(&bytes).as_bytes());
    }
    Ok(hasher.finalize().to_hex().to_string())
}

/// `path` relative to `base` with `/` between components, or its file name when it lies
/// outside `base`.
pub fn relative_name(base: &Path, path: &Path) -> String {
    match path.strip_prefix(base) {
        Ok(rel) if !rel.as_os_str().is_empty() => {
            let parts: Vec<String> =
                rel.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
            parts.join("/")
        }
        _ => path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
    }
}

/// The folder that [`find_files`]'s results are named relative to: the folder itself, a glob's
/// leading components without wildcards, or a file's parent folder.
pub fn base_folder(pattern: &Path) -> PathBuf {
    if pattern.is_dir() {
        return pattern.to_path_buf();
    }
    if pattern.to_string_lossy().contains(['*', '?', '[']) {
        let mut base = PathBuf::new();
        for c in pattern.components() {
            if c.as_os_str().to_string_lossy().contains(['*', '?', '[']) {
                break;
            }
            base.push(c);
        }
        return base;
    }
    pattern.parent().map(Path::to_path_buf).unwrap_or_default()
}

/// Split polygon `poly` into a triangle fan, checking indices fit in `u32`.
fn fan(poly: &[u64], faces: &mut Vec<[u32; 3]>) -> Result<(), String> {
    if poly.len() < 3 {
        return Err(format!("a face has {} vertices, at least 3 are needed", poly.len()));
    }
    let cast = |i: u64| u32::try_from(i).map_err(|_| format!("vertex index {i} is too large"));
    for k in 1..poly.len() - 1 {
        faces.push([cast(poly[0])?, cast(poly[k])?, cast(poly[k + 1])?]);
    }
    Ok(())
}

fn parse_obj(bytes: &[u8]) -> Result<Mesh, String> {
    let options = tobj::LoadOptions {
        triangulate: false,
        single_index: false,
        ignore_points: true,
        ignore_lines: true,
    };
    let mut reader = BufReader::new(Cursor::new(bytes));
    let (models, _materials) =
        tobj::load_obj_buf(&mut reader, &options, |_| Err(tobj::LoadError::OpenFileFailed))
            .map_err(|e| e.to_string())?;
    // tobj gives each group (model) its own positions, in first-use order; equal positions are
    // merged again so that groups stay connected.
    let mut mesh = Mesh::default();
    let mut index: std::collections::HashMap<[u32; 3], u64> = std::collections::HashMap::new();
    for model in models {
        let m = model.mesh;
        let mut local = Vec::with_capacity(m.positions.len() / 3);
        for p in m.positions.chunks_exact(3) {
            let key = [p[0].to_bits(), p[1].to_bits(), p[2].to_bits()];
            let next = mesh.vertices.len() as u64;
            let k = *index.entry(key).or_insert(next);
            if k == next {
                mesh.vertices.push([p[0], p[1], p[2]]);
            }
            local.push(k);
        }
        let arities: Vec<usize> = if m.face_arities.is_empty() {
            vec![3; m.indices.len() / 3]
        } else {
            m.face_arities.iter().map(|&a| a as usize).collect()
        };
        let mut start = 0;
        for arity in arities {
            let end = start + arity;
            let poly: Vec<u64> = m
                .indices
                .get(start..end)
                .ok_or("face indices end early")?
                .iter()
                .map(|&i| {
                    local
                        .get(i as usize)
                        .copied()
                        .ok_or(format!("face index {i} past the positions"))
                })
                .collect::<Result<_, _>>()?;
            fan(&poly, &mut mesh.faces)?;
            start = end;
        }
    }
    Ok(mesh)
}

fn parse_stl(bytes: &[u8]) -> Result<Mesh, String> {
    let mut cursor = Cursor::new(bytes);
    let stl = stl_io::read_stl(&mut cursor).map_err(|e| e.to_string())?;
    let vertices = stl.vertices.iter().map(|v| v.0).collect();
    let mut faces = Vec::with_capacity(stl.faces.len());
    for f in &stl.faces {
        fan(&f.vertices.map(|i| i as u64), &mut faces)?;
    }
    Ok(Mesh { vertices, faces })
}

fn parse_ply(bytes: &[u8]) -> Result<Mesh, String> {
    use ply_rs::ply::Property;
    let parser = ply_rs::parser::Parser::<ply_rs::ply::DefaultElement>::new();
    let ply = parser.read_ply(&mut Cursor::new(bytes)).map_err(|e| e.to_string())?;
    let scalar = |p: Option<&Property>| -> Option<f64> {
        Some(match p? {
            Property::Char(v) => *v as f64,
            Property::UChar(v) => *v as f64,
            Property::Short(v) => *v as f64,
            Property::UShort(v) => *v as f64,
            Property::Int(v) => *v as f64,
            Property::UInt(v) => *v as f64,
            Property::Float(v) => *v as f64,
            Property::Double(v) => *v,
            _ => return None,
        })
    };
    let list = |p: &Property| -> Option<Vec<i64>> {
        Some(match p {
            Property::ListChar(v) => v.iter().map(|&i| i as i64).collect(),
            Property::ListUChar(v) => v.iter().map(|&i| i as i64).collect(),
            Property::ListShort(v) => v.iter().map(|&i| i as i64).collect(),
            Property::ListUShort(v) => v.iter().map(|&i| i as i64).collect(),
            Property::ListInt(v) => v.iter().map(|&i| i as i64).collect(),
            Property::ListUInt(v) => v.iter().map(|&i| i as i64).collect(),
            _ => return None,
        })
    };
    let mut mesh = Mesh::default();
    for (i, element) in
        ply.payload.get("vertex").map(Vec::as_slice).unwrap_or_default().iter().enumerate()
    {
        let mut p = [0.0f32; 3];
        for (c, key) in ["x", "y", "z"].iter().enumerate() {
            p[c] = scalar(element.get(*key)).ok_or(format!("vertex {i} has no numeric `{key}`"))?
                as f32;
        }
        mesh.vertices.push(p);
    }
    for (i, element) in
        ply.payload.get("face").map(Vec::as_slice).unwrap_or_default().iter().enumerate()
    {
        let indices = element
            .get("vertex_indices")
            .or_else(|| element.get("vertex_index"))
            .and_then(list)
            .ok_or(format!("face {i} has no integer list `vertex_indices`"))?;
        let poly: Vec<u64> = indices
            .iter()
            .map(|&k| u64::try_from(k).map_err(|_| format!("face {i} has a negative index {k}")))
            .collect::<Result<_, _>>()?;
        fan(&poly, &mut mesh.faces)?;
    }
    Ok(mesh)
}

/// OFF: an `OFF` header line (optionally with the counts on it), `#` comments, the counts
/// `vertices faces edges`, one `x y z` per vertex, one `k i₁ … i_k [color]` per face.
fn parse_off(bytes: &[u8]) -> Result<Mesh, String> {
    let mut tokens: Vec<Vec<String>> = Vec::new();
    for line in BufReader::new(Cursor::new(bytes)).lines() {
        let line = line.map_err(|e| e.to_string())?;
        let content = line.split('#').next().unwrap_or_default().trim();
        if !content.is_empty() {
            tokens.push(content.split_whitespace().map(String::from).collect());
        }
    }
    let mut lines = tokens.into_iter();
    let mut header = lines.next().ok_or("empty file")?;
    let first = header.remove(0);
    if !first.ends_with("OFF") {
        return Err(format!("expected the `OFF` header, found `{first}`"));
    }
    if header.is_empty() {
        header = lines.next().ok_or("missing the counts line")?;
    }
    let number = |s: &str, what: &str| s.parse::<usize>().map_err(|_| format!("bad {what} `{s}`"));
    let nv = number(header.first().ok_or("missing the vertex count")?, "vertex count")?;
    let nf = number(header.get(1).ok_or("missing the face count")?, "face count")?;
    let mut mesh = Mesh::default();
    for i in 0..nv {
        let line = lines.next().ok_or(format!("the file ends at vertex {i} of {nv}"))?;
        if line.len() < 3 {
            return Err(format!("vertex {i} has {} coordinates", line.len()));
        }
        let mut p = [0.0f32; 3];
        for c in 0..3 {
            p[c] =
                line[c].parse().map_err(|_| format!("vertex {i}: bad coordinate `{}`", line[c]))?;
        }
        mesh.vertices.push(p);
    }
    for i in 0..nf {
        let line = lines.next().ok_or(format!("the file ends at face {i} of {nf}"))?;
        let k = number(&line[0], "face size")?;
        let poly: Vec<u64> = line
            .get(1..=k)
            .ok_or(format!("face {i} lists fewer than {k} indices"))?
            .iter()
            .map(|s| s.parse::<u64>().map_err(|_| format!("face {i}: bad index `{s}`")))
            .collect::<Result<_, _>>()?;
        fan(&poly, &mut mesh.faces)?;
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    const CUBE_OBJ: &str =
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n\
        vt 0 0\nvt 1 0\nvt 1 1\n\
        f 1/1 4/2 3/3 2/1\nf 5/1 6/2 7/3 8/1\ng side\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n";

    fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, bytes).unwrap();
        path
    }

    #[test]
    fn obj_quads_become_fans_and_groups_merge() {
        let dir = tempfile::tempdir().unwrap();
        let mesh = load_mesh(&write(dir.path(), "cube.obj", CUBE_OBJ.as_bytes())).unwrap();
        assert_eq!(mesh.vertices.len(), 8);
        assert_eq!(mesh.faces.len(), 12);
        // First-use order: 1 4 3 2 5 6 7 8 become 0 1 2 3 4 5 6 7.
        assert_eq!(mesh.vertices[1], [0.0, 1.0, 0.0]);
        assert_eq!(mesh.faces[0], [0, 1, 2]);
        assert_eq!(mesh.faces[1], [0, 2, 3]);
        assert_eq!(mesh.faces[4], [0, 3, 5]);
    }

    #[test]
    fn off_ply_and_stl_read_the_same_tetrahedron() {
        let dir = tempfile::tempdir().unwrap();
        let off = "OFF\n# a comment\n4 4 6\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3 255 0 0\n";
        let ply = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n\
            property float z\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n\
            0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";
        let a = load_mesh(&write(dir.path(), "t.off", off.as_bytes())).unwrap();
        let b = load_mesh(&write(dir.path(), "t.PLY", ply.as_bytes())).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.faces, vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]);
        let mut stl = Vec::new();
        crate::export::write_stl(&mut stl, &a).unwrap();
        let c = load_mesh(&write(dir.path(), "t.stl", &stl)).unwrap();
        assert_eq!(c.faces.len(), 4);
        assert_eq!(c.vertices.len(), 4);
        let ascii =
            "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n\
            endloop\nendfacet\nendsolid t\n";
        let d = load_mesh(&write(dir.path(), "a.stl", ascii.as_bytes())).unwrap();
        assert_eq!(d.faces.len(), 1);
    }

    fn error(name: &str, text: &str) -> String {
        let dir = tempfile::tempdir().unwrap();
        let err = load_mesh(&write(dir.path(), name, text.as_bytes())).unwrap_err();
        let message = err.to_string();
        assert!(message.contains(name), "`{message}` does not name the file");
        message
    }

    #[test]
    fn bad_files_name_the_file_and_the_problem() {
        assert!(error("empty.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n").ends_with("no faces"));
        let nan = error("nan.off", "OFF\n3 1 0\n0 0 0\nnan 0 0\n0 1 0\n3 0 1 2\n");
        assert!(nan.ends_with("vertex 1 has a coordinate that is not finite"), "{nan}");
        let inf = error("inf.obj", "v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n");
        assert!(inf.contains("not finite"), "{inf}");
        let range = error("range.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n");
        assert!(range.ends_with("face 0 indexes vertex 7 but there are 3 vertices"), "{range}");
        let obj_range = error("range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n");
        assert!(obj_range.contains("range.obj: "), "{obj_range}");
        assert!(error("junk.ply", "not a ply file\n").contains("cannot parse"));
        assert!(error("junk.off", "COFF?\n").contains("cannot parse"));
        assert!(error("short.stl", "solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0\n")
            .contains("cannot parse"));
        assert!(error("x.dae", "<xml/>").contains("unsupported extension"));
    }

    #[test]
    fn missing_and_unreadable_paths_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nowhere");
        let err = find_files(&missing).unwrap_err();
        assert_eq!(err.to_string(), format!("{}: no such file or folder", missing.display()));
        let err = load_mesh(&missing.join("a.obj")).unwrap_err();
        assert!(matches!(err, LoadError::Missing { .. }));
        // A folder named like a mesh cannot be read as a file.
        let folder = dir.path().join("folder.obj");
        std::fs::create_dir(&folder).unwrap();
        let err = load_mesh(&folder).unwrap_err();
        assert!(matches!(err, LoadError::Io { .. }), "{err}");
        assert!(err.to_string().contains("folder.obj: cannot read"));
        let empty = tempfile::tempdir().unwrap();
        assert!(matches!(find_files(empty.path()).unwrap_err(), LoadError::NoFiles { .. }));
    }

    #[test]
    fn folders_and_globs_list_files_in_name_order() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["b.obj", "a.OFF", "c.txt", "d.stl"] {
            write(dir.path(), name, b"");
        }
        let names = |files: Vec<PathBuf>| -> Vec<String> {
            files.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect()
        };
        assert_eq!(names(find_files(dir.path()).unwrap()), ["a.OFF", "b.obj", "d.stl"]);
        let glob = dir.path().join("*.obj");
        assert_eq!(names(find_files(&glob).unwrap()), ["b.obj"]);
        let one = dir.path().join("d.stl");
        assert_eq!(names(find_files(&one).unwrap()), ["d.stl"]);
        assert!(matches!(
            find_files(&dir.path().join("*.ply")).unwrap_err(),
            LoadError::NoFiles { .. }
        ));
    }

    #[test]
    fn fingerprint_follows_content() {
        let dir = tempfile::tempdir().unwrap();
        let a = write(dir.path(), "a.obj", b"v 0 0 0");
        let before = fingerprint(dir.path(), std::slice::from_ref(&a)).unwrap();
        assert_eq!(before, fingerprint(dir.path(), std::slice::from_ref(&a)).unwrap());
        write(dir.path(), "a.obj", b"v 0 0 1");
        assert_ne!(before, fingerprint(dir.path(), &[a]).unwrap());
    }

    #[test]
    fn fingerprint_follows_relative_names_not_the_folder() {
        let (one, two) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        for root in [one.path(), two.path()] {
            std::fs::create_dir_all(root.join("kit/sub")).unwrap();
            write(&root.join("kit"), "a.obj", b"v 0 0 0");
            write(&root.join("kit/sub"), "b.obj", b"v 0 0 1");
        }
        let digest = |root: &Path, pattern: &str| {
            let pattern = root.join(pattern);
            let base = base_folder(&pattern);
            fingerprint(&base, &find_files(&pattern).unwrap()).unwrap()
        };
        assert_eq!(digest(one.path(), "kit"), digest(two.path(), "kit"));
        assert_eq!(digest(one.path(), "kit/*/*.obj"), digest(two.path(), "kit/*/*.obj"));
        assert_eq!(base_folder(&one.path().join("kit/*/*.obj")), one.path().join("kit"));
        assert_eq!(base_folder(&one.path().join("kit/a.obj")), one.path().join("kit"));
        assert_eq!(
            relative_name(&one.path().join("kit"), &one.path().join("kit/sub/b.obj")),
            "sub/b.obj"
        );
        // A renamed file is another input.
        std::fs::rename(two.path().join("kit/a.obj"), two.path().join("kit/c.obj")).unwrap();
        assert_ne!(digest(one.path(), "kit"), digest(two.path(), "kit"));
    }
}
