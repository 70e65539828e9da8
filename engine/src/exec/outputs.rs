//! Writing `outputs:`: artifacts copied out of the store to the paths the pipeline names,
//! atomically (CSV for a table going to a `.csv` path; a gathered output as one table with its
//! axis columns).

use std::io::Write;
use std::path::Path;

use crate::artifact;
use crate::exec::job::error_chain;
use crate::plan::{Plan, PlannedOutput};

/// The Parquet bytes of a gathered `outputs:` entry: every member's table with its axis columns.
pub(crate) fn gathered_output(
    plan: &Plan<'_>,
    members: &[(usize, Vec<u8>)],
    out: &PlannedOutput,
) -> Result<Vec<u8>, String> {
    let mut tables = Vec::with_capacity(members.len());
    for (stage, bytes) in members {
        let (batch, _) =
            artifact::parquet_to_table(bytes.clone()).map_err(|e| error_chain(&e).join(": "))?;
        tables.push((&plan.stages[*stage].axis_values, batch));
    }
    let refs: Vec<_> = tables.iter().map(|(t, b)| (*t, b)).collect();
    let table = artifact::gather_tables(&refs).map_err(|e| error_chain(&e).join(": "))?;
    artifact::table_to_parquet(&table, &out.ty).map_err(|e| error_chain(&e).join(": "))
}

/// Write `bytes` (an artifact of type `ty`) to `path` atomically: CSV when a table goes to a
/// `.csv` path, the stored bytes otherwise.
pub fn write_output(bytes: &[u8], ty: &crate::ArtifactType, path: &Path) -> Result<(), String> {
    let csv = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    let data = if csv && ty.form == crate::Form::Table {
        let (batch, _) =
            artifact::parquet_to_table(bytes.to_vec()).map_err(|e| error_chain(&e).join(": "))?;
        artifact::table_to_csv(&batch).map_err(|e| error_chain(&e).join(": "))?
    } else {
        bytes.to_vec()
    };
    write_atomic(path, &data).map_err(|e| e.to_string())
}

/// Write to a temporary file beside `path`, flush, rename. The file gets the permissions any
/// new file gets (0666 less the umask), not the owner-only ones of a temporary file: results
/// are meant to be read by others.
pub fn write_atomic(path: &Path, data: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir)?;
    let mut builder = tempfile::Builder::new();
    builder.prefix(".pipeline-");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let mut tmp = builder.tempfile_in(&dir)?;
    tmp.write_all(data)?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}
