//! The `load_meshes` stage kind: a folder, glob or file of OBJ/STL/PLY/OFF meshes as a meshes
//! artifact, one row per file in file-name order, with a `name` column holding the file stem.
//!
//! Ids are the positions in the sorted file list, so a file keeps its id when another one is
//! skipped. With `skip_bad: true` a bad file is left out and recorded: the output table's
//! schema metadata key `skipped` holds a JSON list of `{"file", "error"}` objects (visible in the
//! exported Parquet file), and each skip is also sent as a progress message. Without it the first
//! bad file fails the stage with an error naming the file.
//!
//! The path resolves against the working directory. It says where the data lives, not what it
//! is, so it stays out of the key ([`LOCATION_PARAMS`](StageKind::LOCATION_PARAMS)): the key
//! holds [`fingerprint`], a digest of the files' names relative to the folder and of their
//! contents, so moving the folder (or reading it on another machine) recomputes nothing, and
//! changed files make the stage stale. Nothing in the output depends on the folder either (the
//! `skipped` records name files relatively).

use std::path::{Path, PathBuf};

use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use geometry::load::{base_folder, find_files, load_mesh, relative_name, LoadError};
use geometry::Mesh;
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifacts::meshes;
use crate::artifacts::MESHES;

/// The schema metadata key listing skipped files.
pub const SKIPPED_KEY: &str = "skipped";

/// The `load_meshes` kind.
pub struct LoadMeshes;

/// The `with:` block of `load_meshes`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct LoadMeshesParams {
    /// A folder (its .obj, .stl, .ply and .off files, not recursive), a glob such as
    /// `data/kit/*.obj`, or one file; relative to the working directory.
    pub path: String,
    /// Leave out files that cannot be loaded (recorded in the table's `skipped` metadata)
    /// instead of failing.
    pub skip_bad: bool,
}

impl StageKind for LoadMeshes {
    type Params = LoadMeshesParams;
    const KIND: &'static str = "load_meshes";
    /// 2: the path left the key; the fingerprint hashes relative names and content digests.
    const VERSION: u32 = 2;
    const LOCATION_PARAMS: &'static [&'static str] = &["path"];
    const DOC: &'static str =
        "a folder or glob of OBJ/STL/PLY/OFF meshes, one row per file in name order, with a clear error per bad file";
    const INPUTS: &'static [Port] = &[];
    const OUTPUTS: &'static [Port] = &[Port::new(
        "meshes",
        MESHES,
        "one mesh per file (id = position in the sorted file list), with a `name` column (file stem)",
    )];

    fn validate(p: &LoadMeshesParams) -> Result<(), ParamError> {
        if p.path.trim().is_empty() {
            return Err(ParamError::new("path", "must name a folder, glob or file"));
        }
        Ok(())
    }

    fn fingerprint(p: &LoadMeshesParams) -> Result<Option<String>, StageError> {
        fingerprint(p).map(Some)
    }

    fn run(p: &LoadMeshesParams, ctx: &Context) -> Result<Outputs, StageError> {
        let files = find_files(Path::new(&p.path)).map_err(StageError::other)?;
        let base = base_folder(Path::new(&p.path));
        ctx.progress().set_total(files.len() as u64);
        let loaded: Vec<Result<Mesh, LoadError>> = files
            .par_iter()
            .map(|path| {
                let mesh = load_mesh(path);
                ctx.progress().advance(1);
                mesh
            })
            .collect();
        let mut rows = Vec::with_capacity(files.len());
        let mut names = Vec::with_capacity(files.len());
        let mut skipped = Vec::new();
        for (id, (path, mesh)) in files.iter().zip(loaded).enumerate() {
            match mesh {
                Ok(mesh) => {
                    rows.push((id as u32, mesh));
                    names.push(stem(path));
                }
                Err(e) if p.skip_bad => {
                    ctx.progress().message(&format!("skipped {e}"));
                    // Named relatively, so that the output does not depend on the folder.
                    let name = relative_name(&base, path);
                    let error = e.to_string().replacen(&path.display().to_string(), &name, 1);
                    skipped.push(serde_json::json!({ "file": file_name(path), "error": error }));
                }
                Err(e) => return Err(StageError::other(e)),
            }
        }
        let mut table = meshes::to_table_with_names(&rows, &names);
        if !skipped.is_empty() {
            let mut schema = table.schema().as_ref().clone();
            schema
                .metadata
                .insert(SKIPPED_KEY.to_string(), serde_json::Value::Array(skipped).to_string());
            table = table.with_schema(std::sync::Arc::new(schema)).map_err(StageError::other)?;
        }
        Ok(Outputs::from([("meshes".to_string(), Artifact::Table(table))]))
    }
}

/// A digest of the names and contents of the files `params.path` names, for the engine to mix
/// into the stage's key so that changed files make the stage stale.
pub fn fingerprint(params: &LoadMeshesParams) -> Result<String, StageError> {
    let files: Vec<PathBuf> = find_files(Path::new(&params.path)).map_err(StageError::other)?;
    let base = base_folder(Path::new(&params.path));
    geometry::load::fingerprint(&base, &files).map_err(StageError::other)
}

fn stem(path: &Path) -> String {
    path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

fn file_name(path: &Path) -> String {
    path.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    const TRIANGLE: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";

    fn run(path: &Path, skip_bad: bool) -> Result<arrow::record_batch::RecordBatch, StageError> {
        let registry = crate::registry();
        let stage = registry.get("load_meshes").unwrap();
        let params = serde_json::json!({ "path": path.to_string_lossy(), "skip_bad": skip_bad });
        let resolved = stage.resolve(&params).unwrap();
        let mut out = stage.run(&resolved, &Context::for_test([], 0))?;
        match out.remove("meshes") {
            Some(Artifact::Table(t)) => Ok(t),
            other => panic!("not a table: {other:?}"),
        }
    }

    fn folder() -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("b.obj"), TRIANGLE).unwrap();
        std::fs::write(dir.path().join("a.off"), "OFF\n3 1 0\n0 0 0\n1 0 0\n0 0 1\n3 0 1 2\n")
            .unwrap();
        std::fs::write(dir.path().join("c.obj"), "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
        std::fs::write(dir.path().join("d.obj"), TRIANGLE).unwrap();
        dir
    }

    #[test]
    fn bad_file_fails_the_stage_naming_it() {
        let dir = folder();
        let err = run(dir.path(), false).unwrap_err().to_string();
        assert!(err.contains("c.obj") && err.contains("not finite"), "{err}");
    }

    #[test]
    fn skip_bad_records_the_skip_and_keeps_ids() {
        let dir = folder();
        let table = run(dir.path(), true).unwrap();
        let rows = meshes::from_table(&table).unwrap();
        assert_eq!(rows.iter().map(|(id, _)| *id).collect::<Vec<_>>(), vec![0, 1, 3]);
        assert_eq!(meshes::names(&table).unwrap(), vec!["a", "b", "d"]);
        let skipped: serde_json::Value =
            serde_json::from_str(&table.schema().metadata()[SKIPPED_KEY]).unwrap();
        assert_eq!(skipped[0]["file"], "c.obj");
        let error = skipped[0]["error"].as_str().unwrap();
        assert!(error.starts_with("c.obj: ") && error.contains("not finite"), "{error}");
    }

    #[test]
    fn missing_folder_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("kit");
        let err = run(&missing, true).unwrap_err().to_string();
        assert_eq!(err, format!("{}: no such file or folder", missing.display()));
    }

    #[test]
    fn fingerprint_changes_with_the_files() {
        let dir = folder();
        let params =
            LoadMeshesParams { path: dir.path().to_string_lossy().into_owned(), skip_bad: true };
        let before = fingerprint(&params).unwrap();
        std::fs::write(dir.path().join("d.obj"), "v 0 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
        assert_ne!(before, fingerprint(&params).unwrap());
    }
}
