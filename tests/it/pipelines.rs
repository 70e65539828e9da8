//! The shipped pipelines in `pipelines/` are valid: `pipeline check` accepts every one.

use std::path::Path;
use std::process::Command;

#[test]
fn every_shipped_pipeline_checks() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files: Vec<_> = std::fs::read_dir(root.join("pipelines"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "yaml"))
        .collect();
    files.sort();
    let names: Vec<String> =
        files.iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(names, ["components.yaml", "grasp.yaml", "quick.yaml"]);
    for file in &files {
        let out = Command::new(env!("CARGO_BIN_EXE_pipeline"))
            .arg("check")
            .arg(file)
            .current_dir(root)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{} does not check:\n{}",
            file.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
